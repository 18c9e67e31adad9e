"""Serve a recording to browsers: rerun's web viewer and the recording's data on one bind address, stopped with
the command.

One child process, the native rerun binary with `--serve-web` and no file: its HTTP port serves the viewer (HTML,
JS, Wasm), its gRPC port the data, which this process sends it from the file with rerun's own importer (under the
file's recording id) before it prints the URL. The URL names the data (`?url=rerun+http://HOST:G/proxy`), so a
browser opens the flight rather than rerun's welcome screen. (Given the file itself, rerun 0.41's server keeps a
thread spinning at about 90 % of a core once the file is read; fed over gRPC it idles.)

The child runs in its own process group and is asked to get SIGTERM when this process dies (PR_SET_PDEATHSIG, so a
replay killed with SIGKILL leaves nothing behind); SIGTERM, SIGHUP and SIGINT stop it, and the command waits for it.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any
from urllib.parse import quote

from planner.errors import InputError

LOOPBACK = "127.0.0.1"
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)
START_TIMEOUT_S = 30.0  # the binary is 300 MB: its first start on a cold, busy machine takes seconds
STOP_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class WebView:
    """Where a served recording is: the bind address and the two ports (HTTP viewer, gRPC data)."""

    bind: str
    http_port: int
    data_port: int

    def url(self, host: str) -> str:
        """The page that opens the recording, for a browser that reaches this machine as `host`."""
        h = _url_host(host)
        data = f"rerun+http://{h}:{self.data_port}/proxy"
        return f"http://{h}:{self.http_port}/?url={quote(data, safe='')}"

    def hosts(self) -> list[str]:
        """What a browser may reach the server as: the bind address; where every interface listens, this machine's
        name and the address of each interface that is up (loopback last)."""
        if not self.everywhere:
            return [self.bind]
        import psutil

        families = (
            (socket.AF_INET, socket.AF_INET6) if ipaddress.ip_address(self.bind).version == 6 else (socket.AF_INET,)
        )
        up = {nic for nic, st in psutil.net_if_stats().items() if st.isup}
        found = {
            ipaddress.ip_address(a.address.split("%")[0])
            for nic, addrs in psutil.net_if_addrs().items()
            if nic in up
            for a in addrs
            if a.family in families
        }
        usable = sorted((a for a in found if not a.is_link_local), key=lambda a: (a.is_loopback, a.version, a))
        return [socket.gethostname(), *map(str, usable)]

    def local_host(self) -> str:
        """The address this machine reaches the server at."""
        if not self.everywhere:
            return self.bind
        return "::1" if ipaddress.ip_address(self.bind).version == 6 else LOOPBACK

    @property
    def everywhere(self) -> bool:
        return ipaddress.ip_address(self.bind).is_unspecified


def _url_host(host: str) -> str:
    try:
        return f"[{host}]" if ipaddress.ip_address(host).version == 6 else host
    except ValueError:  # a host name
        return host


def _bindable(bind: str, port: int, flag: str) -> int:
    """`port` (option `flag`) on `bind` (0: a free one, chosen by the system); InputError when it is taken or
    not this machine's."""
    family = socket.AF_INET6 if ipaddress.ip_address(bind).version == 6 else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server's own listener: TIME_WAIT is free
        try:
            s.bind((bind, port))
        except OSError as exc:
            if exc.errno == errno.EADDRNOTAVAIL:
                raise InputError(f"--bind {bind}: not an address of this machine") from None
            raise InputError(f"{flag} {port}: the port is busy on {bind}: pick another (0: any free port)") from None
        return int(s.getsockname()[1])


def choose(bind: str, http_port: int, data_port: int) -> WebView:
    """The address and ports to serve on, each port checked free (0: any free one); one line naming a bad one."""
    try:
        ipaddress.ip_address(bind)
    except ValueError:
        raise InputError(
            f"--bind {bind!r}: not an IP address (127.0.0.1: this machine only; 0.0.0.0: every interface)"
        ) from None
    for flag, port in (("--port", http_port), ("--data-port", data_port)):
        if not 0 <= port <= 65535:
            raise InputError(f"{flag} {port}: not a TCP port (0 to 65535; 0: any free port)")
    if http_port == data_port != 0:
        raise InputError(f"--port and --data-port are both {http_port}: the viewer and its data need a port each")
    http = _bindable(bind, http_port, "--port")
    data = _bindable(bind, data_port, "--data-port")
    while data == http:  # the system handed out the port just probed for the viewer again
        data = _bindable(bind, 0, "--data-port")
    return WebView(bind, http, data)


def _die_with_parent() -> Callable[[], None] | None:
    """A preexec_fn asking the kernel to send the child SIGTERM when the thread that started it ends (Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    prctl = ctypes.CDLL(None, use_errno=True).prctl
    parent = os.getpid()

    def preexec() -> None:
        prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the parent died before the request took effect
            os._exit(1)

    return preexec


def _spawn(view: WebView, log: IO[bytes]) -> subprocess.Popen[bytes]:
    from fleet.hub.recording import rerun_cli

    cmd = [rerun_cli(), "--serve-web", "--bind", view.bind]
    cmd += ["--web-viewer-port", str(view.http_port), "--port", str(view.data_port)]
    for host in view.hosts():  # the viewer's page fetches the data from another origin: allow it (CORS)
        cmd += ["--cors-allow-origin", f"http://{_url_host(host)}:{view.http_port}"]
    return subprocess.Popen(
        cmd,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=log,  # warnings and errors only: what tells why it stopped
        env={**os.environ, "RUST_LOG": "warn"},
        process_group=0,
        preexec_fn=_die_with_parent(),
    )


def _last_line(log: IO[bytes]) -> str:
    log.seek(0)
    lines = [ln.strip() for ln in log.read().decode(errors="replace").splitlines() if ln.strip()]
    return lines[-1][-200:] if lines else "no message"


def _wait_listening(proc: subprocess.Popen[bytes], view: WebView, log: IO[bytes]) -> None:
    """Until the child listens on both ports; InputError with its last log line if it exits first."""
    import psutil

    want = {view.http_port, view.data_port}
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise InputError(f"the rerun web server exited with {proc.returncode} at start ({_last_line(log)})")
        with contextlib.suppress(psutil.Error):
            conns = psutil.Process(proc.pid).net_connections(kind="tcp")
            if want <= {c.laddr.port for c in conns if c.status == psutil.CONN_LISTEN}:
                return
        time.sleep(0.05)
    raise InputError(f"the rerun web server did not listen on ports {sorted(want)} within {START_TIMEOUT_S:.0f} s")


def _readable(path: Path, tmp: Path) -> tuple[Path, Any]:
    """The file to send and its first recording's store (application and recording id); of a file cut short (its
    writer killed), a copy in `tmp` of the whole messages before the cut. InputError if it holds no recording."""
    try:
        stores = _recordings(path)
    except Exception as exc:  # noqa: BLE001 - rerun raises several kinds for a bad file
        from viz.rrd import rewrite_whole

        whole = tmp / "whole.rrd"
        stores = _recordings(whole) if rewrite_whole(path, whole) else []
        if not stores:
            raise InputError(f"{path}: cannot read it as a rerun recording ({exc})") from None
        print(f"replay: {path} is cut short ({exc}): serving the whole messages before the cut", flush=True)
        path = whole
    if not stores:
        raise InputError(f"{path}: holds no recording (a blueprint alone?)")
    return path, stores[0]


def _feed(path: Path, store: Any, view: WebView) -> None:
    """Send the recording to the server under the file's own application and recording id (no empty twin)."""
    import rerun as rr

    rec = rr.RecordingStream(store.application_id, recording_id=store.recording_id, send_properties=False)
    rec.connect_grpc(f"rerun+http://{_url_host(view.local_host())}:{view.data_port}/proxy")
    rec.log_file_from_path(path)
    rec.flush(timeout_sec=60.0)
    rec.disconnect()


def _recordings(path: Path) -> list:
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a file without footer: RrdReader scans it, and says so
        return list(RrdReader(str(path)).recordings())


class _Stopped(Exception):
    """A stop signal arrived (its name)."""


def _raise_stopped(signum: int, _frame: object) -> None:
    raise _Stopped(signal.Signals(signum).name)


@contextlib.contextmanager
def _on_stop_signals(handler: Callable[[int, object], None] | int) -> Iterator[None]:
    """SIGTERM, SIGHUP and SIGINT handled by `handler` (or ignored: signal.SIG_IGN) while the block runs."""
    old = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, previous in old.items():
            signal.signal(s, previous)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM to the child's process group, then SIGKILL if it has not ended within STOP_TIMEOUT_S."""
    if proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def serve(path: Path, view: WebView) -> int:
    """Serve `path` (main thread) until a stop signal: 0; or until the server ends by itself: 1, its last log line
    printed. Whatever ends it, the server is stopped and waited for before this returns."""
    with tempfile.TemporaryFile() as log, tempfile.TemporaryDirectory(prefix="tello-fleet-web-") as tmp:
        source, store = _readable(path, Path(tmp))
        proc, stopped = None, None
        try:
            with _on_stop_signals(_raise_stopped):
                proc = _spawn(view, log)
                _wait_listening(proc, view, log)
                _feed(source, store, view)
                _announce(path, view)
                proc.wait()
        except _Stopped as stop:
            stopped = str(stop)
        finally:
            if proc is not None:
                with _on_stop_signals(signal.SIG_IGN):  # a second signal must not cut the cleanup short
                    _stop(proc)
        if stopped is not None:
            print(f"replay: {stopped}: the web server stopped", flush=True)
            return 0
        assert proc is not None
        print(f"replay: the rerun web server exited with {proc.returncode} ({_last_line(log)})", file=sys.stderr)
        return 1


def _announce(path: Path, view: WebView) -> None:
    """The URL that opens the recording; where every interface listens, one per name or address of this machine."""
    urls = [view.url(h) for h in view.hosts()]
    if len(urls) == 1:
        print(f"replay: serving {path} at {urls[0]} (Ctrl-C or SIGTERM stops)", flush=True)
        return
    print(f"replay: serving {path} on every interface (Ctrl-C or SIGTERM stops), at", flush=True)
    print("\n".join(f"  {u}" for u in urls), flush=True)

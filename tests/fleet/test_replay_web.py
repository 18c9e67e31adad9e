"""`tello-fleet replay FILE --web`: the URL it prints opens the flight in a real browser (Debian's Chromium driven by
Playwright, skipped where either is missing), several serve side by side, and a stop signal — or the command's
death — leaves nothing of it running: no process, no listening port."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import headless_browser as browser
import numpy as np
import psutil
import pytest

from fleet.cli import main
from fleet.hub.flight_log import FlightLog
from fleet.wire.messages import SwarmState
from fleet.wire.modes import Mode
from planner.shapes import Shape

START_S = 90.0  # until the command prints its URL (rerun's 300 MB binary, cold, on a busy 2-core machine)


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A flight log of three drones, 10 s at 120 Hz, with a shape, modes and an event (fleet.hub.flight_log)."""
    path = tmp_path_factory.mktemp("web") / "flight-web.rrd"
    names = ("tello1", "tello2", "tello3")
    log = FlightLog(path, names, 0, "flight-web", r_cover=0.3)
    log.shape(1, Shape(np.ones((20, 20), bool), 0.05), "square")
    for i in range(3):
        log.mode(0, i, Mode.PLANNER)
    for k in range(1200):
        t_ns = int(k * 1e9 / 120)
        a = 2 * np.pi * k / 1200 + np.arange(3) * 2 * np.pi / 3
        p = np.c_[np.cos(a), np.sin(a), np.ones(3)]
        v = np.c_[-np.sin(a), np.cos(a), np.zeros(3)]
        state = SwarmState(
            k, 0, k * 1000, np.arange(3), p, np.tile([0, 0, 0, 1.0], (3, 1)), np.zeros(3), v, np.ones(3, bool)
        )
        log.on_swarm(state, t_ns)
        if k % 12 == 0:
            log.mission(t_ns, 1, 1, (0.0, 0.0), 0.0)
    log.event(int(5e9), 20, "tello2: half way")
    log.close()
    return path


@dataclass
class Served:
    proc: subprocess.Popen[str]
    urls: list[str]  # as printed
    started: list[psutil.Process]  # every process the command started
    ports: set[int]  # every port they listen on
    lines: list[str]  # its output, read by `reader`
    reader: threading.Thread

    def output(self) -> str:
        """All it printed (once it has ended)."""
        self.reader.join(10)
        return "".join(self.lines)

    def data_port(self, url: str) -> int:
        return int(re.search(r"%3A(\d+)%2Fproxy", url).group(1))


def _serve(path: Path, *options: str, netns: str | None = None) -> Served:
    """`tello-fleet replay PATH --web OPTIONS` in its own process (in network namespace `netns`), once it has
    printed where it serves."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    inside = ["ip", "netns", "exec", netns] if netns else []
    proc = subprocess.Popen(
        [*inside, sys.executable, "-m", "fleet.cli", "replay", str(path), "--web", *options],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + START_S
    while not _announced(lines) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    if not _announced(lines):
        proc.kill()
        pytest.fail(f"replay --web printed no URL: {lines} {proc.stderr.read()[-2000:]}")
    urls = re.findall(r"http://\S+\?url=\S+", "".join(lines))
    started = psutil.Process(proc.pid).children(recursive=True)
    ports = {c.laddr.port for p in started for c in p.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN}
    return Served(proc, urls, started, ports, lines, reader)


def _announced(lines: list[str]) -> bool:
    text = "".join(lines)
    return "replay: serving" in text and (", at\n" not in text or text.count("\n  http") >= 2)


def _listening(ports: set[int]) -> set[int]:
    return {c.laddr.port for c in psutil.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN} & ports


def _running(procs: list[psutil.Process]) -> list[psutil.Process]:
    alive = []
    for p in procs:
        try:
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                alive.append(p)
        except psutil.NoSuchProcess:
            pass
    return alive


def _assert_nothing_left(served: Served, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while (_running(served.started) or _listening(served.ports)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _running(served.started), [p.cmdline() for p in _running(served.started)]
    assert not _listening(served.ports), _listening(served.ports)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT], ids=lambda s: s.name)
def test_a_stop_signal_stops_everything_it_started(recording, sig):
    served = _serve(recording, "--port", "0")
    (url,) = served.urls
    assert url.startswith("http://127.0.0.1:")  # loopback by default
    (server,) = served.started  # the rerun binary, alone, in a process group of its own
    assert server.name() == "rerun" and os.getpgid(server.pid) == server.pid != os.getpgid(served.proc.pid)
    assert len(served.ports) == 2 and served.data_port(url) in served.ports
    addresses = {c.laddr.ip for c in server.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN}
    assert addresses == {"127.0.0.1"}
    assert server.cpu_percent(interval=1.0) < 50  # fed over gRPC, it idles (given the file, it spins at ~90 %)
    served.proc.send_signal(sig)
    assert served.proc.wait(30) == 0
    assert f"{sig.name}: the web server stopped" in served.output()
    _assert_nothing_left(served)


def test_a_killed_replay_leaves_nothing_running(recording):
    served = _serve(recording, "--port", "0")
    assert served.started and served.ports
    served.proc.kill()  # SIGKILL: no handler runs; the kernel tells the server (PR_SET_PDEATHSIG)
    assert served.proc.wait(30) == -signal.SIGKILL
    _assert_nothing_left(served)


def test_bad_web_options_are_one_line(recording, capsys):
    f, missing, junk = str(recording), str(recording.with_name("missing.rrd")), recording.with_name("junk.rrd")
    junk.write_bytes(b"RRF2" + bytes(60))
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = str(busy.getsockname()[1])
        cases = [
            (["--web", "--port", port], f"--port {port}: the port is busy on 127.0.0.1", "0: any free"),
            (["--web", "--port", "0", "--data-port", port], f"--data-port {port}: the port is busy"),
            (["--web", "--port", "70000"], "--port 70000: not a TCP port"),
            (["--web", "--port", "5000", "--data-port", "5000"], "both 5000"),
            (["--web", "--bind", "lab"], "--bind 'lab': not an IP address"),
            (["--web", "--bind", "203.0.113.7"], "--bind 203.0.113.7: not an address of this machine"),
            (["--port", "9090"], "apply to --web"),
        ]
        for options, *needles in cases:
            assert main(["replay", f, *options]) == 2, options
            (err,) = capsys.readouterr().err.strip().splitlines()
            assert all(n in err for n in needles), err
    for bad, needle in ((missing, "missing.rrd: no such recording"), (str(junk), "junk.rrd: cannot read it")):
        assert main(["replay", bad, "--web", "--port", "0"]) == 2
        (err,) = capsys.readouterr().err.strip().splitlines()
        assert needle in err, err


def test_a_recording_cut_short_is_served_up_to_the_cut(recording, tmp_path):
    """A flight log whose writer was killed: the whole messages before the cut are served, and it says so."""
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(recording.read_bytes()[: recording.stat().st_size * 2 // 3])
    served = _serve(cut, "--port", "0")
    assert len(served.urls) == 1 and len(served.ports) == 2
    served.proc.send_signal(signal.SIGTERM)
    assert served.proc.wait(30) == 0
    assert "cut.rrd is cut short" in served.output() and "serving the whole messages before the cut" in served.output()
    _assert_nothing_left(served)


# --- in a real browser ------------------------------------------------------------------------------------------


def _browser_or_skip() -> None:
    reason = browser.missing()
    if reason:
        pytest.skip(reason)


@pytest.mark.slow
def test_the_printed_urls_open_the_flights_side_by_side_in_a_browser(recording):
    _browser_or_skip()
    chosen = (_free_port(), _free_port())
    a = _serve(recording, "--port", str(chosen[0]), "--data-port", str(chosen[1]))
    b = _serve(recording, "--port", "0", "--bind", "127.0.0.2")  # another address of this machine, as a lab's
    try:
        (url_a,), (url_b,) = a.urls, b.urls
        assert a.ports == set(chosen) and url_a.startswith(f"http://127.0.0.1:{chosen[0]}/?url=")
        assert url_b.startswith("http://127.0.0.2:") and not a.ports & b.ports
        data_a, data_b = f"127.0.0.1:{a.data_port(url_a)}", f"127.0.0.2:{b.data_port(url_b)}"
        need = recording.stat().st_size // 2  # the recording's chunks, as the viewer's gRPC stream carries them
        got_a, got_b = browser.open_pages([url_a, url_b], [(data_a, need), (data_b, need)])
        for got, mine, other in ((got_a, data_a, data_b), (got_b, data_b, data_a)):
            assert got.get(mine, 0) >= need, (need, got)
            assert other not in got  # each page reads its own server's data
        assert got_a[url_a.split("/")[2]] > 1_000_000  # the viewer itself (its Wasm) from the HTTP port
    finally:
        for s in (a, b):
            s.proc.send_signal(signal.SIGTERM)
    for s in (a, b):
        assert s.proc.wait(30) == 0
        _assert_nothing_left(s)


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


LAB, LAPTOP = "10.77.0.1", "10.77.0.2"  # addresses inside the test's own namespaces only
PROBE = "import socket, sys\nfor p in sys.argv[2:]:\n    socket.create_connection((sys.argv[1], int(p)), 5).close()"


@pytest.fixture
def lab_network():
    """Two network namespaces this test creates, joined by a veth pair: the lab's machine (LAB) and a laptop
    (LAPTOP); always deleted. Skipped with the reason where namespaces are not permitted."""
    if shutil.which("ip") is None:
        pytest.skip("the `ip` tool is not installed")
    tag = os.getpid()
    machine, laptop = f"tfwebm{tag}", f"tfwebl{tag}"
    made = []
    try:
        for ns in (machine, laptop):
            done = _ip("netns", "add", ns)
            if done.returncode != 0:
                pytest.skip(f"cannot create a network namespace: {done.stderr.strip()}")
            made.append(ns)
        steps = [
            ["link", "add", f"vm{tag}", "type", "veth", "peer", "name", f"vl{tag}"],
            ["link", "set", f"vm{tag}", "netns", machine],
            ["link", "set", f"vl{tag}", "netns", laptop],
        ]
        for ns, dev, addr in ((machine, f"vm{tag}", LAB), (laptop, f"vl{tag}", LAPTOP)):
            steps += [["-n", ns, "addr", "add", f"{addr}/24", "dev", dev]]
            steps += [["-n", ns, "link", "set", dev, "up"], ["-n", ns, "link", "set", "lo", "up"]]
        for step in steps:
            done = _ip(*step)
            if done.returncode != 0:
                pytest.skip(f"cannot set up the namespaces ({' '.join(step)}): {done.stderr.strip()}")
        yield machine, laptop
    finally:
        for ns in made:
            _ip("netns", "delete", ns)
        assert not set(made) & set(_ip("netns", "list").stdout.split())


def _in(ns: str, *cmd: str, timeout: float) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    return subprocess.run(["ip", "netns", "exec", ns, *cmd], capture_output=True, text=True, env=env, timeout=timeout)


@pytest.mark.slow
@pytest.mark.netns
def test_the_lab_network_serves_when_asked_and_only_then(recording, lab_network):
    """On the lab's machine, one replay with --bind 0.0.0.0 and one with the default; from a laptop on the lab
    network, the first's printed URL opens the flight in a browser, the second's ports refuse."""
    _browser_or_skip()
    machine, laptop = lab_network
    lab = _serve(recording, "--port", "0", "--bind", "0.0.0.0", netns=machine)
    local = _serve(recording, "--port", "0", netns=machine)
    try:
        assert len(lab.urls) >= 3 and lab.urls[-1].startswith("http://127.0.0.1:")  # name, LAB, loopback
        (url,) = [u for u in lab.urls if u.startswith(f"http://{LAB}:")]
        for port in local.ports:  # the default listens on loopback only: the laptop is refused
            refused = _in(laptop, sys.executable, "-c", PROBE, LAB, str(port), timeout=30)
            assert refused.returncode != 0 and "ConnectionRefusedError" in refused.stderr, refused.stderr
        assert _in(laptop, sys.executable, "-c", PROBE, LAB, *map(str, lab.ports), timeout=30).returncode == 0
        need = recording.stat().st_size // 2
        wants = [(f"{LAB}:{lab.data_port(url)}", need)]
        script = browser.__file__
        done = _in(laptop, sys.executable, script, json.dumps({"urls": [url], "wants": wants}), timeout=300)
        assert done.returncode == 0, done.stderr[-3000:]
        (got,) = json.loads(done.stdout.splitlines()[-1])
        assert got.get(wants[0][0], 0) >= need, (need, got)
    finally:
        for s in (lab, local):
            s.proc.send_signal(signal.SIGTERM)
    for s in (lab, local):
        assert s.proc.wait(30) == 0
        assert not _running(s.started)

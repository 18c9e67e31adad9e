"""What a real lab throws at the fleet, injected on the wire in short 4-drone dry runs: hostile datagrams on
the link's control and state ports, a manager killed or stopped mid-mission, every link lost."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

from fleet.commands.dryrun.world import DryRunFaults, free_link_ports, mission_of
from fleet.commands.dryrun.world import spawned_dry_run as dry_run

pytestmark = [pytest.mark.slow, pytest.mark.timeout(200)]
N = 4
HOSTILE_PER_S = 60.0  # per drone, from its own address (sim fault); with the blaster ≥ 10 000 over the run


def _blast(stop: threading.Event, counts: dict, ports: tuple[int, int]) -> None:
    """Datagrams from the drones' IPs (other ports) and from elsewhere to the link's control and state ports
    (forged, corrupt, huge)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(N + 1)]
    for k, s in enumerate(socks):
        s.bind((f"127.0.0.{k + 2}" if k < N else "127.0.0.1", 0))
    payloads = [b"ok", b"\xcc\x18\x01\xb9", b"x" * 3000, b"mid:-1;h:50;bat:80;\r\n", b"", b"error"]
    i = 0
    try:
        while not stop.is_set() and i < 8000:
            s = socks[i % len(socks)]
            s.sendto(payloads[i % len(payloads)], ("127.0.0.1", ports[i % 2]))
            counts["sent"] = i = i + 1
            time.sleep(0.002)
    finally:
        for s in socks:
            s.close()


def test_hostile_datagrams_on_the_link_ports_do_not_stop_reception(tmp_path: Path) -> None:
    stop, counts, ports = threading.Event(), {"sent": 0}, free_link_ports()  # a lab's are 8889 and 8890
    blaster = threading.Thread(target=_blast, args=(stop, counts, ports), daemon=True)
    blaster.start()
    try:
        s = dry_run(
            N,
            tmp_path,
            mission=mission_of("S", N, hold_s=8.0),
            faults=DryRunFaults(sim=tuple(f"tello{k}:hostile={HOSTILE_PER_S}" for k in range(1, N + 1))),
            link_ports=ports,
        )
    finally:
        stop.set()
        blaster.join(5.0)
    dropped = {n: sum(c["dropped"].values()) for n, c in s["link"].items()}
    assert sum(dropped.values()) + counts["sent"] >= 10_000, (dropped, counts)
    assert all(d >= 800 for d in dropped.values()), dropped  # from each drone's own address, all kinds
    assert all(c["dropped"][k] > 0 for c in s["link"].values() for k in ("oversize", "corrupt", "range", "stray"))
    assert all(c["max_state_age_s"] <= 0.3 for c in s["link"].values()), s["link"]
    assert s["failsafe_events"] == [], s["failsafe_events"]
    assert s["not_landed"] == {} and s["exit_code"] == 0 and s["collisions"] == 0
    assert all(m[-1] == "LANDED" for m in s["modes"].values()), s["modes"]


def test_all_links_lost_names_every_drone_and_lands_those_that_answer_again(tmp_path: Path) -> None:
    # every drone's radio goes silent at 18 s (simulator time, after the take-off even on a loaded host);
    # tello1 and tello2 come back after 4 s, tello3 and tello4 never do
    faults = DryRunFaults(
        sim=(
            "tello1:silent_after=18,silent_for=4",
            "tello2:silent_after=18,silent_for=4",
            "tello3:silent_after=18",
            "tello4:silent_after=18",
        )
    )
    t0 = time.monotonic()
    s = dry_run(N, tmp_path, mission=mission_of("S", N, hold_s=24.0), faults=faults)
    assert s["sim_mission_start_s"] < 17.0, "the radio went silent before the mission started"
    assert time.monotonic() - t0 < 120
    assert s["exit_code"] == 4
    assert sorted(s["not_landed"]) == ["tello3", "tello4"], s["not_landed"]
    assert all("silent" in why for why in s["not_landed"].values())
    assert s["modes"]["tello1"][-1] in ("LANDED", "CONNECTED") and s["modes"]["tello2"][-1] in ("LANDED", "CONNECTED")


# --- the manager dies or hangs: its planners land the fleet ---------------------------------------------------
def _start_dryrun(out: Path, hold_s: float) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fleet.cli",
            "dryrun",
            "--drones",
            str(N),
            "--mission",
            "S",
            "--hold",
            str(hold_s),
            "--out",
            str(out),
        ],
        stdout=subprocess.DEVNULL,
        stderr=open(out.parent / "dryrun.err", "wb"),
        env=env,
    )


def _wait_mission(out: Path, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    """Until the planners' rc reaches the drones (the mission runs), plus 3 s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, (out.parent / "dryrun.err").read_text()[-600:]
        f = out / "rc-receipts.jsonl"
        if f.exists() and f.stat().st_size > 2000:
            time.sleep(3.0)
            return
        time.sleep(0.2)
    raise AssertionError("the mission did not start")


def _heights(out: Path):
    """A NatNet client on the fake mocap: the latest height of every body."""
    from mocap.client import NatNetClient

    port = int(re.search(r"fake Motive on [\d.]+:(\d+)", (out / "sim-tellos.log").read_text()).group(1))
    latest: dict = {}
    client = NatNetClient("127.0.0.1", command_port=port, up_axis="y")
    client.connect()
    client.start(lambda frame, _ns: latest.update(z=[b.position[2] for b in frame.rigid_bodies]))
    return client, latest


def _family(proc: subprocess.Popen):
    kids = psutil.Process(proc.pid).children(recursive=True)
    planners = [p for p in kids if "planner" in p.cmdline()]
    sim = [p for p in kids if "sim-tellos" in p.cmdline()]
    assert len(planners) == N and len(sim) == 1
    return planners, sim[0]


def _reap(procs) -> None:
    for p in procs:
        try:
            p.kill()
        except psutil.Error:
            pass


def test_manager_sigkill_mid_mission_planners_land_every_drone_and_exit(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _start_dryrun(out, hold_s=40.0)
    planners = sim = None
    try:
        _wait_mission(out, proc)
        planners, sim = _family(proc)
        client, latest = _heights(out)
        try:
            time.sleep(0.5)
            assert min(latest["z"]) > 0.6, latest  # flying
            proc.kill()
            t_kill = time.monotonic()
            landed_at = exited_at = None
            while time.monotonic() - t_kill < 12 and (landed_at is None or exited_at is None):
                if landed_at is None and max(latest["z"]) < 0.05:
                    landed_at = time.monotonic() - t_kill
                if exited_at is None and not any(
                    p.is_running() and p.status() != psutil.STATUS_ZOMBIE for p in planners
                ):
                    exited_at = time.monotonic() - t_kill
                time.sleep(0.1)
        finally:
            client.close()
        assert landed_at is not None and landed_at <= 10.0, latest
        assert exited_at is not None and exited_at <= 10.0
    finally:
        proc.kill()
        _reap((planners or []) + ([sim] if sim else []))


def test_manager_sigstop_20s_drones_landed_before_it_resumes(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _start_dryrun(out, hold_s=40.0)
    planners = sim = None
    try:
        _wait_mission(out, proc)
        planners, sim = _family(proc)
        client, latest = _heights(out)
        try:
            time.sleep(0.5)
            assert min(latest["z"]) > 0.6, latest
            proc.send_signal(signal.SIGSTOP)
            time.sleep(20.0)
            z_before_resume = list(latest["z"])
            planners_left = [p for p in planners if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
            proc.send_signal(signal.SIGCONT)
        finally:
            client.close()
        assert max(z_before_resume) < 0.05, z_before_resume
        assert planners_left == []
        proc.wait(90)  # resumed: it finds its planners gone and its drones down, and ends
        summary = json.loads((out / "summary.json").read_text())
        assert summary["not_landed"] == {}, summary["modes"]
    finally:
        proc.kill()
        _reap((planners or []) + ([sim] if sim else []))

"""`sim-tellos --rc-log / --frame-log`: every accepted rc stamped on receipt, every mocap frame's transmit stamp."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest

from fleet.commands.sim_tellos import JsonLines

pytestmark = pytest.mark.timeout(60)


def test_rc_and_frame_logs_hold_what_the_drones_and_the_mocap_client_saw(tmp_path, sim_tellos) -> None:
    from mocap.client import NatNetClient

    rc_log, frame_log = tmp_path / "rc.jsonl", tmp_path / "frames.jsonl"
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frames = []
    try:
        with sim_tellos(2, "--rc-log", str(rc_log), "--frame-log", str(frame_log)) as (_, port, eps):
            client.bind(("127.0.0.1", 0))
            sent = []
            for ep, data in [
                (eps[0], b"rc 10 -20 30 0"),
                (eps[1], b"rc 1 2 3 4"),
                (eps[0], b"rc 200 0 0 0"),
                (eps[0], b"battery?"),
                (eps[0], b"rc -5 0 0 7"),
            ]:
                before = time.monotonic_ns()
                client.sendto(data, ep)
                sent.append(before)
                time.sleep(0.02)
            after = time.monotonic_ns()
            with NatNetClient("127.0.0.1", command_port=port, up_axis="y") as mocap:
                mocap.connect()
                mocap.start(lambda frame, recv_ns: frames.append(frame))
                deadline = time.monotonic() + 3.0
                while len(frames) < 20 and time.monotonic() < deadline:
                    time.sleep(0.02)
    finally:
        client.close()
    rows = [json.loads(line) for line in rc_log.read_text().splitlines()]
    # the refused rc (200 is out of range) and the read command are not rc receipts
    assert [(r["drone"], r["rc"]) for r in rows] == [
        ("tello1", [10, -20, 30, 0]),
        ("tello2", [1, 2, 3, 4]),
        ("tello1", [-5, 0, 0, 7]),
    ]
    for row, t0, t1 in zip(rows, [sent[0], sent[1], sent[4]], [sent[1], sent[2], after], strict=True):
        assert t0 < row["recv_ns"] < t1
    logged = {f["frame"]: f["transmit_ns"] for f in map(json.loads, frame_log.read_text().splitlines())}
    assert len(frames) >= 20
    assert all(logged[f.frame_number] == f.transmit_timestamp for f in frames)  # the stamp the frame carried


def test_frame_log_needs_the_mocap_and_logs_stop_at_their_bound(tmp_path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "sim-tellos", "--frame-log", str(tmp_path / "f")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2 and "--frame-log needs --mocap-port" in proc.stderr
    log = JsonLines(tmp_path / "bounded.jsonl", max_lines=2)
    for k in range(5):
        log.write({"frame": k})
    log.close()
    assert (tmp_path / "bounded.jsonl").read_text().splitlines() == ['{"frame":0}', '{"frame":1}']
    assert (log.lines, log.skipped) == (2, 3)

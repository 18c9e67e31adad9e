"""A dry run reading its mocap from `fake-mocap --replay` of a capture this test writes: the simulator's NatNet
stream recorded by `tello-fleet mocap-record`. Every frame of the capture reaches the manager, none is missed."""

from __future__ import annotations

import itertools
import re
import subprocess
import sys
import time

import pytest

from fleet.commands.dryrun.world import mission_of, sim_command, spawned_dry_run
from mocap import natnet
from mocap.capture import read_capture

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]
RECORD_S = 4.0


def record_simulator(path, n: int) -> None:
    log = path.with_suffix(".sim-tellos.log")
    with open(log, "wb") as err:
        sim = subprocess.Popen(
            sim_command(n, "--mocap-port", "0"),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=err,
        )
    try:
        port, deadline = None, time.monotonic() + 30
        while port is None and time.monotonic() < deadline and sim.poll() is None:
            m = re.search(r"fake Motive on [\d.]+:(\d+)", log.read_text())
            port = m and int(m.group(1))
            time.sleep(0.05)
        assert port, "sim-tellos did not start its fake mocap"
        rec = subprocess.run(
            [
                sys.executable,
                "-m",
                "fleet.cli",
                "mocap-record",
                "--out",
                str(path),
                "--command-port",
                str(port),
                "--duration",
                str(RECORD_S),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert rec.returncode == 0, rec.stderr
        assert "2 rigid bodies" in rec.stdout and "none malformed" in rec.stdout, rec.stdout
    finally:
        sim.terminate()
        sim.wait(10)


def test_dry_run_reads_every_frame_of_a_replayed_capture(tmp_path):
    capture_path = tmp_path / "sim.pcapng"
    record_simulator(capture_path, 2)
    capture = read_capture(capture_path)
    numbers = [natnet.decode_frame(natnet.decode_header(f.data)[1], (4, 1)).frame_number for f in capture.frames]
    assert len(numbers) >= 0.8 * 120 * RECORD_S

    s = spawned_dry_run(2, tmp_path / "run", mission=mission_of("S", 2, hold_s=1.0), mocap_replay=capture_path)
    assert s["mocap_replay_frames"] == len(numbers)
    assert s["mocap_frames_received"] == len(numbers), "every frame of the capture reached the manager"
    assert (s["mocap_first_frame"], s["mocap_last_frame"]) == (numbers[0], numbers[-1])
    assert s["mocap_frames_missed"] == sum(b - a - 1 for a, b in itertools.pairwise(numbers))  # the capture's own gaps
    assert s["replay_exit_code"] == 0 and s["rrd_verified"], s

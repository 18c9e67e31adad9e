"""The benchmark's path for 5 s: fake server (process) -> client -> StatePublisher -> hub -> subscriber (process)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # end to end, 5 s of frames through three processes
BENCH = Path(__file__).resolve().parents[2] / "bench" / "bench_mocap_e2e.py"


def test_ten_bodies_at_120hz_lose_no_frame():
    proc = subprocess.run([sys.executable, str(BENCH), "--seconds", "5"], capture_output=True, text=True, timeout=90)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["frames_lost"] == 0 and r["lost_mocap_to_client"] == 0 and r["lost_publisher_to_subscriber"] == 0
    assert r["frames_published"] >= 0.9 * 5 * 120  # the server really streamed at its rate
    assert r["frames_received_by_subscriber"] == r["frames_published"]
    assert r["duplicates_at_subscriber"] == 0 and r["malformed"] == 0 and r["unknown_bodies"] == 0
    lat = r["latency_transmit_to_subscriber"]
    assert 0 < lat["p50_ms"] <= lat["p99_ms"] <= lat["max_ms"] < 1000  # measured, finite, one host clock
    assert r["subscriber_exit"] == 0

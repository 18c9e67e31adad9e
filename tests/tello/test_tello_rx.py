"""The receive path (fleet.hub.tello_rx) and the simulated radio (sim_backend.radio), pure parts; the out-dir check
and the failsafe bounds (one-line errors naming the directory / key)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from fleet.hub.config import FailsafeConfig
from fleet.hub.out_dir import check_out_dir
from fleet.hub.tello_rx import check_state, plausible_reply
from planner.errors import InputError
from sim_backend.radio import Link, parse_link, parse_spec
from tello.sdk import StateReport

STATE = StateReport(h=90, bat=80, time=12).encode()


def test_state_is_checked_field_by_field() -> None:
    assert check_state(STATE).h == 90
    with pytest.raises(InputError, match="'bat'=9080 out of range"):
        check_state(STATE.replace(b";bat:", b";bat:90"))
    with pytest.raises(InputError, match="not ASCII"):
        check_state(b"\xcc\x18\x01\xb9")
    with pytest.raises(InputError, match="missing"):
        check_state(STATE[:60])


def test_a_reply_must_fit_its_command() -> None:
    assert plausible_reply("land", "ok") and plausible_reply("land", "error Motor stop")
    assert not plausible_reply("battery?", "ok") and plausible_reply("battery?", "87")
    assert not plausible_reply("land", "87") and not plausible_reply("takeoff", "okay?")


def test_radio_loss_delay_burst_and_order() -> None:
    spec = parse_spec("bad")
    assert (spec.delay, spec.jitter, spec.loss) == (80, 40, 0.10)
    link = Link(spec, np.random.default_rng(1))
    due = [link.due(k * 0.05) for k in range(20000)]
    kept = [(k * 0.05, d) for k, d in enumerate(due) if d is not None]
    assert 0.09 < 1 - len(kept) / len(due) < 0.11
    delays = np.array([d - t for t, d in kept])
    assert 0.075 < delays.mean() < 0.085 and delays.min() >= 0.04 - 1e-9 and delays.max() <= 0.12 + 1e-9
    assert all(a[1] <= b[1] for a, b in itertools.pairwise(kept))  # one queue: order kept
    bursty = Link(parse_spec("loss=0.1,burst=5"), np.random.default_rng(2))
    lost = np.array([bursty.due(0.0) is None for _ in range(50000)])
    edges = np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0]))  # starts and ends of the loss runs
    runs = edges[1::2] - edges[::2]
    assert 0.08 < lost.mean() < 0.12 and 4.0 < runs.mean() < 6.0
    assert parse_link("tello2:up:typical")[:2] == ("tello2", "up")
    with pytest.raises(InputError, match="loss must be within"):
        parse_spec("loss=1.5")
    with pytest.raises(InputError, match="'volume=3' is not key=value"):
        parse_spec("volume=3")


def test_failsafe_thresholds_have_named_upper_bounds() -> None:
    with pytest.raises(InputError, match=r"link_timeout_s: must be at most 5 s"):
        FailsafeConfig(link_timeout_s=1e6)
    with pytest.raises(InputError, match=r"planner_timeout_s: must be at most 3 s"):
        FailsafeConfig(planner_timeout_s=math.inf)


def test_out_dir_is_checked_before_take_off(tmp_path: Path) -> None:
    assert check_out_dir(tmp_path / "new", 1.0).is_dir()
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        import os

        if os.geteuid() != 0:  # root writes anywhere
            with pytest.raises(InputError, match=f"output directory '{ro}' is not writable"):
                check_out_dir(ro, 1.0)
    finally:
        ro.chmod(0o700)
    with pytest.raises(InputError, match=r"MB free, below failsafe.out_min_free_mb = 1e\+09 MB"):
        check_out_dir(tmp_path, 1e9)


def test_rc_sender_measures_the_one_way_delay_with_battery_probes() -> None:
    import socket
    import threading
    import time

    from fleet.node import rc_sender
    from fleet.node.rc_sender import RcSender

    drone = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    drone.bind(("127.0.0.1", 0))
    drone.settimeout(0.2)
    stop = threading.Event()
    replies: list[threading.Timer] = []

    def answer() -> None:  # a drone 60 ms away each way: `battery?` answered after 120 ms, rc never
        while not stop.is_set():
            try:
                data, addr = drone.recvfrom(64)
            except TimeoutError:
                continue
            if data == b"battery?":
                replies.append(threading.Timer(0.12, drone.sendto, (b"87\r\n", addr)))
                replies[-1].start()

    t = threading.Thread(target=answer, daemon=True)
    t.start()
    old = rc_sender.PROBE_S
    rc_sender.PROBE_S = 0.2
    try:
        with RcSender(drone.getsockname(), max_rate_hz=50, probe=True) as rc:
            rc.set_enabled(True)
            assert rc.one_way_s() == 0.0
            t0 = time.monotonic()
            while time.monotonic() - t0 < 2.0:
                rc.send((0, 10, 0, 0))
                time.sleep(0.03)
            assert rc.stats.rtt_samples >= 5
            assert 0.055 <= rc.one_way_s() <= 0.08
    finally:
        rc_sender.PROBE_S = old
        stop.set()
        t.join(1.0)
        for reply in replies:  # none may send on the socket once it is closed
            reply.cancel()
            reply.join(1.0)
        drone.close()

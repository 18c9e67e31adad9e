"""`tello-fleet sim-tellos` and `calibrate` as subprocesses: endpoints printed, answers, signals, bad options."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time

import pytest


def start_sim(*extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "sim-tellos", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_tello_cli_sim_tellos_prints_endpoints_answers_and_exits_0_on_signal(sig: int) -> None:
    state = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    proc = None
    try:
        state.bind(("127.0.0.1", 0))
        client.bind(("127.0.0.1", 0))
        state.settimeout(3.0)
        client.settimeout(3.0)
        proc = start_sim(
            "--count",
            "3",
            "--base-port",
            "0",
            "--state-port",
            str(state.getsockname()[1]),
            "--fault",
            "tello3:battery=7",
        )
        assert proc.stdout is not None
        lines = [proc.stdout.readline().split() for _ in range(3)]
        assert [name for name, _ in lines] == ["tello1", "tello2", "tello3"]
        endpoints = [(addr.split(":")[0], int(addr.split(":")[1])) for _, addr in lines]
        assert [host for host, _ in endpoints] == ["127.0.0.2", "127.0.0.3", "127.0.0.4"]
        replies = []
        for ep in endpoints:
            client.sendto(b"command", ep)
            replies.append(client.recvfrom(64))
        assert replies == [(b"ok", ep) for ep in endpoints]
        client.sendto(b"takeoff", endpoints[2])
        assert client.recvfrom(64) == (b"error", endpoints[2])  # the low-battery fault refuses takeoff
        _, source = state.recvfrom(1024)
        assert source in endpoints
        proc.send_signal(sig)
        assert proc.wait(timeout=5) == 0
    finally:
        state.close()
        client.close()
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()


def test_tello_cli_sim_tellos_streams_true_poses_over_natnet(sim_tellos) -> None:
    from mocap.client import NatNetClient

    with sim_tellos(2, "--spacing", "0.7") as (_, port, _):
        with NatNetClient("127.0.0.1", command_port=port, up_axis="y") as client:
            client.connect()
            assert client.model_definitions() == {1: "tello1", 2: "tello2"}
            deadline = time.monotonic() + 3.0
            while client.latest() is None and time.monotonic() < deadline:
                time.sleep(0.02)
            frame, _ = client.latest()
    positions = {b.id: b.position for b in frame.rigid_bodies}
    assert positions[1] == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    assert positions[2] == pytest.approx((0.0, 0.7, 0.0), abs=1e-6)  # Z-up world after the Y-up stream


@pytest.mark.parametrize(
    ("args", "culprit"),
    [
        (["sim-tellos", "--fault", "tello1"], "fault 'tello1' is not of the form"),
        (["sim-tellos", "--fault", "tello4:loss=0.1"], "unknown drones ['tello4']"),
        (["sim-tellos", "--param", "gian_xy=1"], "unknown Tello parameter 'gian_xy'"),
        (["sim-tellos", "--host-ip", "10.1.2.3"], "--host-ip must be a loopback address"),
        (["sim-tellos", "--count", "0"], "--count"),
        (["sim-tellos", "--count", "2", "--param", "tello3:delay_xy=0.3"], "--param tello3:delay_xy=0.3: no drone"),
        (["sim-tellos", "--param", "tello1:takeoff_height=1"], "per drone only gain_xy, tau_xy, delay_xy"),
        (["sim-tellos", "--param", "tello1:delay_xy=5"], "tello1:delay_xy=5: TelloParams.delay_xy must be within"),
        (["sim-tellos", "--param", "tau_xy=-0.8"], "--param tau_xy=-0.8: TelloParams.tau_xy must be"),
        (["dryrun", "--sim-param", "tello2:tau_xy=40"], "--sim-param tello2:tau_xy=40: TelloParams.tau_xy must be"),
        (["calibrate", "tello1", "--config", "lab.toml"], "one of the arguments --address --sim is required"),
        (["calibrate", "tello 1", "--config", "lab.toml", "--sim"], "bare TOML key"),
        (["calibrate", "tello1", "--config", "lab.toml", "--address", "tello.local"], "--address must be IP[:PORT]"),
        (["calibrate", "tello1", "--config", "lab.toml", "--sim", "--axes", "xyz"], "calibration axes"),
    ],
)
def test_tello_cli_bad_options_give_one_line_errors(args: list[str], culprit: str, tmp_path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", *args], capture_output=True, text=True, timeout=30, cwd=tmp_path
    )
    assert proc.returncode == 2
    assert culprit in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "lab.toml").exists()


def test_tello_cli_params_per_drone_in_calibrate_names_later_items_win() -> None:
    from fleet.commands.sim_tellos import tello_params

    names = ["tello1", "tello2", "tello3"]
    each = tello_params(["tau_xy=0.8", "tello3:delay_xy=0.3", "tello1:gain_xy=1.2", "tello1:gain_xy=0.9"], names)
    assert [p.tau_xy for p in each] == [0.8, 0.8, 0.8]
    assert [p.delay_xy for p in each] == [0.0, 0.0, 0.3] and [p.gain_xy for p in each] == [0.9, 1.0, 1.0]
    assert tello_params(["command_timeout=4"], names)[1].command_timeout == 4.0


def test_tello_cli_dryrun_flies_the_configs_calibration_unless_told_otherwise() -> None:
    from fleet.commands.dryrun.world import calibrated_response
    from fleet.commands.sim_tellos import tello_params
    from fleet.hub.config import dryrun_config

    cfg = dryrun_config(3, calibration={"tello2": {"gain_xy": 1.2, "tau_xy": 0.8, "delay_xy": 0.3}})
    items = calibrated_response(cfg)
    assert items == ("tello2:gain_xy=1.2", "tello2:tau_xy=0.8", "tello2:delay_xy=0.3")
    each = tello_params([*items, "tello2:delay_xy=0.1"], list(cfg.names))  # a --sim-param after them wins
    assert (each[1].gain_xy, each[1].tau_xy, each[1].delay_xy) == (1.2, 0.8, 0.1) and each[0].delay_xy == 0.0
    assert cfg.drone("tello2").rc.k_v == pytest.approx(100 / 1.2)  # and the planner's sticks follow the gain

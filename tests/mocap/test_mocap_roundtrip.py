"""Fake server -> client over unicast 127.0.0.1 (ephemeral ports): poses, names, faults, keep-alives, hostility."""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest

from mocap import natnet
from mocap.client import NatNetClient
from mocap.errors import MocapInputError
from mocap.fake_server import FakeNatNetServer, Faults
from mocap.sources import CircleSource, StaticSource

RATE = 200.0


def wait_until(predicate: Callable[[], bool], timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


class Collector:
    """Frames handed to the callback, with their receive times."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.frames: list[tuple[natnet.FrameOfData, int]] = []

    def __call__(self, frame: natnet.FrameOfData, recv_ns: int) -> None:
        with self.lock:
            self.frames.append((frame, recv_ns))

    def until(self, predicate: Callable[[list[natnet.FrameOfData]], bool], timeout: float = 3.0) -> list:
        assert wait_until(lambda: predicate([f for f, _ in self.snapshot()]), timeout), "frames did not arrive"
        return [f for f, _ in self.snapshot()]

    def snapshot(self) -> list[tuple[natnet.FrameOfData, int]]:
        with self.lock:
            return list(self.frames)


def streaming(server: FakeNatNetServer, **client_options) -> tuple[NatNetClient, Collector]:
    client = NatNetClient(command_port=server.command_port, **client_options)
    client.connect(timeout=2.0)
    collector = Collector()
    client.start(collector)
    return client, collector


def poses(frame: natnet.FrameOfData) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([b.position for b in frame.rigid_bodies]), np.array([b.quaternion for b in frame.rigid_bodies]))


@pytest.mark.parametrize("version", natnet.SUPPORTED_VERSIONS, ids=lambda v: f"{v[0]}.{v[1]}")
def test_round_trip_each_version(version):
    source = CircleSource(4, radius=1.5, speed=0.8, height=1.2)
    with FakeNatNetServer(source, command_port=0, rate_hz=RATE, version=version) as server:
        client, got = streaming(server)
        with client:
            info = client.server_info
            assert (info.version, info.clock_frequency, info.is_multicast) == (version, 10**9, False)
            assert client.model_definitions() == {1: "tello1", 2: "tello2", 3: "tello3", 4: "tello4"}
            frames = got.until(lambda fs: len(fs) >= 20)
            received = got.snapshot()
            stats = client.stats
    assert stats.malformed == {} and stats.frames >= 20
    worst_p = worst_q = 0.0
    for frame in frames:
        ids, p, q, _ = source.sample(frame.timestamp)  # the server samples the source at the frame's timestamp
        got_p, got_q = poses(frame)
        assert [b.id for b in frame.rigid_bodies] == ids.tolist()
        assert all(b.tracking_valid for b in frame.rigid_bodies)
        worst_p = max(worst_p, np.abs(got_p - p).max())
        worst_q = max(worst_q, np.abs(got_q - q).max())
    assert worst_p <= 2.0**-24  # |x| < 2 m: float32 rounding (half an ulp) and nothing else
    assert worst_q <= 2.0**-25  # |q| < 1
    timestamps = np.array([f.timestamp for f in frames])
    np.testing.assert_allclose(np.diff(timestamps), np.diff([f.frame_number for f in frames]) / RATE, atol=1e-9)
    frame, recv_ns = received[-1]
    assert 0 < client.latency_s(frame) < 0.05  # mid-exposure -> transmit, server side
    assert 0 <= recv_ns - frame.transmit_timestamp < 0.5e9  # same host, same monotonic clock


def test_tracking_loss_shows_as_the_flag_and_nowhere_else():
    source = StaticSource([(1, "a"), (2, "b")], [[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    faults = Faults(lose_tracking={2: (0.15, 0.3)})
    with FakeNatNetServer(source, command_port=0, rate_hz=RATE, faults=faults) as server:
        client, got = streaming(server)
        with client:
            frames = got.until(lambda fs: fs and fs[-1].timestamp > 0.4)
    inside = [f for f in frames if 0.15 <= f.timestamp < 0.3]
    outside = [f for f in frames if not 0.15 <= f.timestamp < 0.3]
    assert len(inside) >= 20 and len(outside) >= 10
    assert all(f.rigid_bodies[0].tracking_valid and not f.rigid_bodies[1].tracking_valid for f in inside)
    assert all(f.rigid_bodies[0].tracking_valid and f.rigid_bodies[1].tracking_valid for f in outside)
    assert all(f.rigid_bodies[1].position == (0.0, 0.0, 0.0) for f in inside)
    assert all(f.rigid_bodies[1].position == (0.0, 1.0, 1.0) for f in outside)


def test_drops_and_pause_are_gaps_in_frame_numbers():
    source = StaticSource([(1, "a")], [[0.0, 0.0, 1.0]])
    faults = Faults(drop_rate=0.2, pause=(0.2, 0.3), seed=4)
    with FakeNatNetServer(source, command_port=0, rate_hz=RATE, faults=faults) as server:
        client, got = streaming(server)
        with client:
            got.until(lambda fs: fs and fs[-1].timestamp > 0.5)
    stats = client.stats  # after the receive thread is joined: counts and frames agree
    frames = [f for f, _ in got.snapshot()]
    numbers = [f.frame_number for f in frames]
    assert numbers == sorted(set(numbers))
    assert not [f for f in frames if 0.2 <= f.timestamp < 0.3]
    assert stats.frames + stats.missed_frames == numbers[-1] - numbers[0] + 1
    assert stats.missed_frames >= 20 + 5  # the 20 paused frames and some of the ~80 others
    dropped = 1 - (len(numbers) / (numbers[-1] - numbers[0] + 1 - 20))
    assert 0.05 < dropped < 0.4


def test_noise_has_the_set_standard_deviation():
    truth = np.array([[1.0, 2.0, 1.0], [-1.0, 0.5, 1.5], [0.0, 0.0, 0.5]])
    source = StaticSource([(1, "a"), (2, "b"), (3, "c")], truth)
    with FakeNatNetServer(source, command_port=0, rate_hz=400, faults=Faults(noise_std=0.01)) as server:
        client, got = streaming(server)
        with client:
            frames = got.until(lambda fs: len(fs) >= 120)
    errors = np.stack([poses(f)[0] - truth for f in frames]).ravel()
    assert abs(errors.std() - 0.01) < 0.001 and abs(errors.mean()) < 0.0015
    assert frames[0].rigid_bodies[0].mean_error == pytest.approx(0.01)


def test_up_axis_is_configurable_on_both_ends():
    source = StaticSource([(1, "a")], [[1.0, 2.0, 3.0]], [[0.0, 0.0, 0.6, 0.8]])
    results = {}
    for server_up, client_up in (("z", "z"), ("y", "z")):
        with FakeNatNetServer(source, command_port=0, rate_hz=RATE, up_axis=server_up) as server:
            client, got = streaming(server, up_axis=client_up)
            with client:
                results[server_up, client_up] = got.until(lambda fs: len(fs) >= 2)[-1].rigid_bodies[0]
    assert results["z", "z"].position == pytest.approx((1.0, 2.0, 3.0))
    # Y-up as Motive streams it, left unconverted: (x, y, z)_world -> (x, z, -y).
    assert results["y", "z"].position == pytest.approx((1.0, 3.0, -2.0))
    assert results["y", "z"].quaternion == pytest.approx((0.0, 0.6, 0.0, 0.8))


def recv_message(sock: socket.socket, want: int, timeout: float = 2.0) -> bytes:
    """The payload of the next packet with message id `want` (frames in between are passed over)."""
    sock.settimeout(timeout)
    for _ in range(1000):
        message_id, payload = natnet.decode_header(sock.recv(65536))
        if message_id == want:
            return payload
    raise AssertionError(f"no message {want}")


def test_server_answers_like_motive_and_drops_silent_clients():
    source = StaticSource([(1, "a")], [[0.0, 0.0, 1.0]])
    with (
        FakeNatNetServer(source, command_port=0, rate_hz=RATE, client_timeout_s=0.3) as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw,
    ):
        raw.bind(("127.0.0.1", 0))
        target = ("127.0.0.1", server.command_port)
        raw.sendto(b"\x00\x00\x00\x00", target)  # the bare connect some clients send
        info = natnet.decode_server_info(recv_message(raw, natnet.NAT_SERVERINFO))
        assert info.version == (4, 1) and raw.getsockname() in server.clients
        raw.sendto(struct.pack("<HH", natnet.NAT_CONNECT, 5) + b"Ping\0", target)  # the older form
        recv_message(raw, natnet.NAT_SERVERINFO)
        recv_message(raw, natnet.NAT_FRAMEOFDATA)  # streaming to us now
        sent = time.monotonic_ns()
        raw.sendto(natnet.encode_echo_request(sent), target)
        echoed, ticks = natnet.decode_echo_response(recv_message(raw, natnet.NAT_ECHORESPONSE))
        assert echoed == sent and sent <= ticks <= time.monotonic_ns()
        raw.sendto(natnet.encode_packet(natnet.NAT_REQUEST, b"SomethingElse\0"), target)
        recv_message(raw, natnet.NAT_UNRECOGNIZED_REQUEST)
        raw.sendto(natnet.encode_packet(natnet.NAT_REQUEST_FRAMEOFDATA), target)
        recv_message(raw, natnet.NAT_FRAMEOFDATA)
        raw.sendto(b"\x07", target)
        raw.sendto(struct.pack("<HH", 999, 0), target)
        assert wait_until(lambda: server.malformed == {"truncated": 1, "bad_message_id": 1})
        # No keep-alives from us: dropped after 0.3 s of silence, then no more frames.
        assert wait_until(lambda: raw.getsockname() not in server.clients, timeout=2.0)
        raw.settimeout(0.1)
        with pytest.raises(TimeoutError):
            for _ in range(10_000):  # drain what was queued before the drop
                raw.recv(65536)


def test_keepalives_hold_the_stream_and_close_disconnects():
    source = StaticSource([(1, "a")], [[0.0, 0.0, 1.0]])
    with FakeNatNetServer(source, command_port=0, rate_hz=RATE, client_timeout_s=0.3) as server:
        client, got = streaming(server, keepalive_s=0.05)
        with client:
            time.sleep(0.6)
            assert client.local_address in server.clients
            count = len(got.snapshot())
            got.until(lambda fs: len(fs) > count + 10)
        assert wait_until(lambda: not server.clients, timeout=1.0)  # NAT_DISCONNECT on close


def test_client_counts_and_skips_every_malformed_packet():
    source = CircleSource(2)
    with (
        FakeNatNetServer(source, command_port=0, rate_hz=RATE) as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker,
    ):
        client, got = streaming(server)
        with client:
            got.until(lambda fs: len(fs) >= 3)
            good = natnet.encode_frame(natnet.FrameOfData(1, (natnet.RigidBody(1, (0.0, 0.0, 0.0)),)), (4, 1))
            bad = [
                b"\x07",  # truncated header
                struct.pack("<HH", 500, 0),  # bad message id
                good[:-3],  # header count beyond the datagram
                natnet.encode_packet(natnet.NAT_FRAMEOFDATA, good[4:-4] + b"ju"),  # half an end-of-data tag
                natnet.encode_packet(natnet.NAT_FRAMEOFDATA, good[4:24] + struct.pack("<i", -4) + good[28:]),
            ]
            for i in range(300):
                attacker.sendto(bad[i % len(bad)], client.local_address)
                if i % 50 == 49:
                    time.sleep(0.01)
            assert wait_until(lambda: sum(client.stats.malformed.values()) == 300)
            frames_before = client.stats.frames
            got.until(lambda fs: len(fs) >= frames_before + 10)
            stats = client.stats
    assert stats.malformed == {"truncated": 180, "bad_message_id": 60, "bad_count": 60}


def test_frames_from_another_host_than_the_server_are_dropped_and_counted(caplog):
    """Well-formed frames forged from 127.0.0.2 (the server is 127.0.0.1) never reach the consumer."""
    with (
        FakeNatNetServer(CircleSource(2), command_port=0, rate_hz=RATE) as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as forger,
    ):
        forger.bind(("127.0.0.2", 0))
        client, got = streaming(server)
        with client:
            got.until(lambda fs: len(fs) >= 3)
            forged = natnet.encode_frame(natnet.FrameOfData(999_999, (natnet.RigidBody(1, (9.0, 9.0, 9.0)),)), (4, 1))
            for _ in range(50):
                forger.sendto(forged, client.local_address)
            assert wait_until(lambda: client.stats.malformed.get("foreign_source") == 50)
            count = len(got.snapshot())
            got.until(lambda fs: len(fs) >= count + 10)  # the server's frames go on
    assert all(f.frame_number != 999_999 for f, _ in got.snapshot())
    warned = [r.getMessage() for r in caplog.records if "not the server" in r.getMessage()]
    assert len(warned) == 1 and "127.0.0.2" in warned[0] and "127.0.0.1" in warned[0]


def test_callback_errors_are_counted_and_streaming_goes_on():
    source = CircleSource(1)

    def failing(frame: natnet.FrameOfData, recv_ns: int) -> None:
        raise RuntimeError("consumer bug")

    with FakeNatNetServer(source, command_port=0, rate_hz=RATE) as server:
        with NatNetClient(command_port=server.command_port) as client:
            client.connect()
            client.start(failing)
            assert wait_until(lambda: client.stats.callback_errors >= 10)
            assert client.stats.frames >= client.stats.callback_errors
            assert client.latest() is not None


def test_connect_to_a_silent_server_times_out_naming_it():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        port = silent.getsockname()[1]
        with NatNetClient(command_port=port) as client:
            start = time.monotonic()
            with pytest.raises(TimeoutError, match=f"NAT_SERVERINFO from 127.0.0.1:{port}"):
                client.connect(timeout=0.3)
            assert time.monotonic() - start < 1.0
            with pytest.raises(RuntimeError, match="connect"):
                client.model_definitions()


def test_bad_arguments_are_named():
    source = CircleSource(1)
    for kwargs, name in (
        ({"up_axis": "x"}, "up_axis"),
        ({"server_ip": "motive"}, "server_ip"),
        ({"multicast_group": "10.0.0.1"}, "multicast"),
        ({"keepalive_s": 0}, "keepalive_s"),
    ):
        with pytest.raises(MocapInputError, match=name):
            NatNetClient(**kwargs)
    for kwargs, name in (
        ({"version": (2, 0)}, "version"),
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"up_axis": "-y"}, "up_axis"),
        ({"host": "10.255.255.1"}, "host"),
    ):
        with pytest.raises(MocapInputError, match=name):
            FakeNatNetServer(source, command_port=0, **kwargs)
    for kwargs, name in (
        ({"noise_std": -1.0}, "noise_std"),
        ({"drop_rate": 1.0}, "drop_rate"),
        ({"lose_tracking": {1: (2.0, 1.0)}}, r"lose_tracking\[1\]"),
        ({"pause": (1.0, 1.0)}, "pause"),
    ):
        with pytest.raises(MocapInputError, match=name):
            Faults(**kwargs)


def test_close_joins_threads_and_closes_sockets():
    server = FakeNatNetServer(CircleSource(1), command_port=0, rate_hz=RATE)
    with server:
        client, got = streaming(server)
        got.until(lambda fs: len(fs) >= 2)
        client.close()
    names = {t.name for t in threading.enumerate()}
    assert not names & {"natnet-client", "fake-natnet"}
    assert client._command.fileno() == -1 and server._command.fileno() == -1

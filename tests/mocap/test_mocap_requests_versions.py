"""NAT_REQUEST as NaturalPoint's SDK clients send it, answered as Motive answers; NatNet versions the client has
never seen (a newer minor: nearest layout and one warning; another major: refused in one line naming it)."""

from __future__ import annotations

import ast
import logging
import pathlib
import random
import socket
import struct
import subprocess
import sys
import threading

import packetclient as pc
import pytest

from mocap import natnet
from mocap.client import NatNetClient
from mocap.errors import MocapInputError
from mocap.fake_server import FakeNatNetServer
from mocap.sources import CircleSource

SENDER = pc.sender("tello-fleet fake-mocap", (3, 1, 0, 0), (4, 1, 0, 0))


def _ask(port: int, datagram: bytes, sock: socket.socket) -> bytes:
    sock.sendto(datagram, ("127.0.0.1", port))
    while True:  # skip frames (this socket connected, so frames stream to it)
        reply = sock.recv(65536)
        if struct.unpack_from("<H", reply)[0] != 7:
            return reply


@pytest.fixture
def served():
    with (
        FakeNatNetServer(CircleSource(2), command_port=0, rate_hz=50) as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock,
    ):
        sock.settimeout(2.0)
        sock.sendto(pc.packet(0, b""), ("127.0.0.1", server.command_port))
        sock.recv(65536)
        yield server, sock


def test_connect_requests_of_the_sample_clients_are_answered_as_motive_does(served):
    server, sock = served
    port = server.command_port
    # NatNetLib's discovery (a 264-byte sender block) and connect: NAT_SERVERINFO, as Motive answers both
    hello = pc.sender("NatNetLib", (4, 1, 0, 0), (4, 1, 0, 0))
    info = pc.server_info("tello-fleet fake-mocap", (3, 1, 0, 0), (4, 1, 0, 0), 10**9, 1511, False, (0, 0, 0, 0))
    assert _ask(port, pc.packet(14, hello), sock) == info
    assert _ask(port, pc.packet(0, hello), sock) == info
    assert _ask(port, pc.request("FrameRate"), sock) == pc.packet(3, pc.f32(50.0))
    assert _ask(port, pc.request("AnalogSamplesPerMocapFrame"), sock) == pc.packet(3, pc.i32(0))
    assert _ask(port, pc.request("TestRequest"), sock) == pc.packet(100, SENDER)
    # the SDK's first request: an internal "service" string with binary after it
    service = pc.packet(2, b"service20,-1,\x00\x8f\xfe\x01\x00\xc3\x28\x07\x00")
    assert _ask(port, service, sock) == pc.packet(100, SENDER)
    # read up to the first NUL: what follows is ignored
    assert _ask(port, pc.request("FrameRate", b"\xff\xfe garbage"), sock) == pc.packet(3, pc.f32(50.0))
    assert server.error is None and not server.malformed


def test_no_request_however_malformed_raises_out_of_the_server(served):
    server, sock = served
    rng = random.Random(7)
    hostile = [
        pc.packet(2, b""),
        pc.packet(2, b"FrameRate"),
        pc.packet(2, b"\xff" * 300),
        pc.packet(2, b"\0" * 5),
        pc.packet(2, b"Frame\x1bRate\0"),
        pc.packet(2, b"Bitstream,4.1" + b"\xc3"),
    ]
    hostile += [pc.packet(2, rng.randbytes(rng.randint(0, 200))) for _ in range(300)]
    answers = [_ask(server.command_port, h, sock) for h in hostile]
    assert all(a == pc.packet(100, SENDER) for a in answers[:1] + answers[2:]), "unknown commands: unrecognized"
    assert answers[1] == pc.packet(3, pc.f32(50.0))  # "FrameRate" without its NUL still reads
    sock.sendto(struct.pack("<HH", 2, 400) + b"short", ("127.0.0.1", server.command_port))  # size beyond the datagram
    assert _ask(server.command_port, pc.request("FrameRate"), sock) == pc.packet(3, pc.f32(50.0))
    assert server.error is None and server.malformed == {"truncated": 1}
    assert server._thread.is_alive()


def test_client_request_returns_the_response_or_none():
    with FakeNatNetServer(CircleSource(1), command_port=0, rate_hz=100) as server:
        with NatNetClient(command_port=server.command_port) as client:
            client.connect()
            assert struct.unpack("<f", client.request("FrameRate")) == (100.0,)
            assert client.request("AnalogSamplesPerMocapFrame") == pc.i32(0)
            assert client.request("TestRequest") is None


def test_request_decoding_never_fails():
    assert natnet.decode_request(b"service20,-1,\x00\x8f\xfe") == "service20,-1,"
    assert natnet.decode_request(b"Frame\xffRate") == "Frame\ufffdRate"
    assert natnet.decode_request(b"") == ""
    with pytest.raises(MocapInputError, match="ASCII"):
        natnet.encode_request("Fr\u00e4meRate")


# ------------------------------------------------------------------ versions


@pytest.mark.parametrize(
    ("announced", "layout"),
    [((4, 2), (4, 2)), ((4, 3), (4, 2)), ((4, 9), (4, 2)), ((3, 2), (3, 1)), ((3, 9), (3, 1)), ((4, 0), (4, 0))],
)
def test_layout_version_is_the_nearest_known_minor(announced, layout):
    assert natnet.layout_version((*announced, 0, 0)) == layout


@pytest.mark.parametrize("major", [0, 2, 5, 255])
def test_unknown_major_is_refused_naming_it(major):
    with pytest.raises(natnet.NatNetDecodeError, match=rf"NatNet {major}\.1: unknown major version {major}"):
        natnet.layout_version((major, 1))


class PacketClientServer:
    """A Motive stand-in built only from packetclient: announces `announced`, streams frames in `layout`."""

    def __init__(self, announced, layout):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.port = self.sock.getsockname()[1]
        self.announced, self.layout = announced, layout
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def run(self):
        client, k = None, 0
        while not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
                if data[:2] == b"\0\0":
                    client = addr
                    self.sock.sendto(
                        pc.server_info(
                            "Motive", (9, 0, 0, 0), (*self.announced, 0, 0), 10**7, 1511, False, (0, 0, 0, 0)
                        ),
                        addr,
                    )
            except TimeoutError:
                pass
            if client is not None:
                c = {
                    "frame": k,
                    "marker_sets": [],
                    "other_markers": [],
                    "skeletons": [],
                    "assets": [],
                    "rigid_bodies": [(1, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), 0.0, 1)],
                    "labeled_markers": [],
                    "force_plates": [],
                    "devices": [],
                    "timecode": 0,
                    "timecode_sub": 0,
                    "timestamp": k / 100,
                    "mid_exposure": 1,
                    "data_received": 2,
                    "transmit": 3,
                    "ptp": (0, 0),
                    "params": 0,
                }
                newer = pc.packet(7, pc.frame(c, *self.layout)[4:] + b"NEWER")  # bytes beyond the end tag
                self.sock.sendto(newer, client)
                k += 1

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()
        self.sock.close()


def test_newer_minor_is_read_with_the_nearest_layout_and_one_warning(caplog):
    frames = []
    with PacketClientServer((4, 5), (4, 2)) as server, caplog.at_level(logging.WARNING, "mocap.client"):
        with NatNetClient(command_port=server.port, up_axis="z") as client:
            info = client.connect()
            client.start(lambda f, ns: frames.append(f))
            for _ in range(100):
                if len(frames) >= 10:
                    break
                threading.Event().wait(0.02)
            stats = client.stats
    assert info.version == (4, 5)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "NatNet 4.5" in warnings[0] and "4.2" in warnings[0], warnings
    assert len(frames) >= 10 and frames[0].rigid_bodies[0].position == (1.0, 2.0, 3.0)
    assert stats.malformed == {} and stats.extended_frames == stats.frames >= 10


def test_unknown_major_is_refused_in_one_line_by_the_cli():
    with PacketClientServer((5, 0), (4, 2)) as server:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "fleet.cli",
                "mocap-record",
                "--out",
                "/dev/null",
                "--command-port",
                str(server.port),
                "--timeout",
                "2",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "NatNet 5.0: unknown major version 5" in proc.stderr, proc.stderr


def test_mocap_imports_nothing_from_the_rest_of_the_project():
    root = pathlib.Path(__file__).resolve().parents[2] / "mocap"
    for path in root.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            for name in names:
                assert name.split(".")[0] not in ("planner", "fleet", "sim_backend"), f"{path.name} imports {name}"

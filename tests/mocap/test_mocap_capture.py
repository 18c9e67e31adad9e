"""NatNet captures: mocap-record's pcapng, pcap/pcapng as tcpdump and Wireshark write them (link types, nanosecond
stamps, IPv4 fragments), the replay server answering from the capture at its timing, bad files in one line."""

from __future__ import annotations

import random
import socket
import struct
import subprocess
import sys
import time

import dpkt
import packetclient as pc
import pytest

from mocap import natnet
from mocap.capture import CaptureWriter, read_capture
from mocap.client import NatNetClient
from mocap.errors import MocapInputError
from mocap.fake_server import FakeNatNetServer
from mocap.replay import ReplayNatNetServer
from mocap.sources import CircleSource

MOTIVE = ("10.0.0.5", 1510)
CLIENT = ("10.0.0.9", 53311)
T0 = 1_765_000_000.0
N_FRAMES = 60


def _frame(k: int) -> bytes:
    c = {
        "frame": 1000 + k,
        "marker_sets": [("tello1", [(0.5, 1.0, 0.25)])],
        "other_markers": [],
        "rigid_bodies": [(1, (0.5, 1.0, 0.25 + k / 1024), (0.0, 0.0, 0.0, 1.0), 0.0005, 1)],
        "skeletons": [],
        "assets": [],
        "labeled_markers": [(65537, (0.5, 1.0, 0.25), 0.014, 4, 0.0)],
        "force_plates": [],
        "devices": [],
        "timecode": 0,
        "timecode_sub": 0,
        "timestamp": 10 + k / 120,
        "mid_exposure": 33_000 + k,
        "data_received": 34_000 + k,
        "transmit": 35_000 + k,
        "ptp": (0, 0),
        "params": 0,
    }
    return pc.frame(c, 3, 0)


def motive_session() -> list[tuple[float, tuple, tuple, bytes]]:
    """A Motive 2.1 / NatNet 3.0 session as the reference notes describe one: (time, src, dst, datagram)."""
    info = pc.server_info("Motive", (2, 1, 0, 0), (3, 0, 0, 0), 3312787, 1511, True, (239, 255, 42, 99))
    rb = {
        "name": "tello1",
        "id": 1,
        "parent": -1,
        "offset": (0.0, 0.0, 0.0),
        "rotation": (0.0, 0.0, 0.0, 1.0),
        "markers": [(0.0625, 0.0, 0.0)],
        "labels": [0],
        "marker_names": ["tello1_1"],
    }
    modeldef = pc.modeldef(
        [
            (1, rb),
            (0, {"name": "tello1", "marker_names": ["tello1_1"]}),
            (0, {"name": "all", "marker_names": ["tello1_1"]}),
        ],
        3,
        0,
    )
    out = [
        (T0, CLIENT, MOTIVE, pc.packet(0, b"\0" * 264)),
        (T0 + 0.001, MOTIVE, CLIENT, info),
        (T0 + 0.002, CLIENT, MOTIVE, pc.packet(2, b"service20,-1,\x00\x8f\xfe\x01\x00\xc3\x28\x07\x00")),
        (T0 + 0.003, MOTIVE, CLIENT, pc.packet(3, b"\x01\x02\x03\x04\x05\x06\x07\x08\x09")),
        (T0 + 0.004, CLIENT, MOTIVE, pc.request("FrameRate")),
        (T0 + 0.005, MOTIVE, CLIENT, pc.packet(3, pc.f32(120.0))),
        (T0 + 0.006, CLIENT, MOTIVE, pc.request("TestRequest")),
        (T0 + 0.007, MOTIVE, CLIENT, pc.packet(100, pc.sender("Motive", (2, 1, 0, 0), (3, 0, 0, 0)))),
        (T0 + 0.008, CLIENT, MOTIVE, pc.packet(4, b"")),
        (T0 + 0.009, MOTIVE, CLIENT, modeldef),
        (T0 + 0.010, ("10.0.0.9", 5353), ("224.0.0.251", 5353), b"\x07\x00\x10\x00not natnet, mDNS"),
    ]
    out += [(T0 + 0.1 + k / 120, ("10.0.0.5", 55000), ("239.255.42.99", 1511), _frame(k)) for k in range(N_FRAMES)]
    return out


def _ipv4(src, dst, data: bytes, ident: int = 1) -> dpkt.ip.IP:
    udp = dpkt.udp.UDP(sport=src[1], dport=dst[1], data=data, ulen=8 + len(data))
    return dpkt.ip.IP(src=socket.inet_aton(src[0]), dst=socket.inet_aton(dst[0]), p=17, id=ident, data=udp)


def write_pcap(path, session, link: str = "ether", nano: bool = False, mtu: int | None = None) -> None:
    """The session as tcpdump writes it: classic pcap, `link` ether / sll (-i any) / raw, IPv4 fragments of `mtu`."""
    linktype = {"ether": dpkt.pcap.DLT_EN10MB, "sll": dpkt.pcap.DLT_LINUX_SLL, "raw": 101}[link]
    with open(path, "wb") as f:
        writer = dpkt.pcap.Writer(f, snaplen=262144, linktype=linktype, nano=nano)
        for n, (t, src, dst, data) in enumerate(session):
            ip = bytes(_ipv4(src, dst, data, ident=n + 1))
            pieces = [ip]
            if mtu is not None and len(ip) > mtu:  # fragment the IP payload in 8-byte units
                header, body = ip[:20], ip[20:]
                step = (mtu - 20) // 8 * 8
                pieces = []
                for at in range(0, len(body), step):
                    chunk = body[at : at + step]
                    more = at + step < len(body)
                    h = bytearray(header)
                    struct.pack_into("!H", h, 2, 20 + len(chunk))
                    struct.pack_into("!H", h, 6, (0x2000 if more else 0) | at // 8)
                    struct.pack_into("!H", h, 10, 0)
                    pieces.append(bytes(h) + chunk)
            for piece in pieces:
                if link == "ether":
                    frame = bytes(
                        dpkt.ethernet.Ethernet(
                            src=b"\x00\x11\x22\x33\x44\x55",
                            dst=b"\x01\x00\x5e\x7f\x2a\x63",
                            type=dpkt.ethernet.ETH_TYPE_IP,
                            data=dpkt.ip.IP(piece),
                        )
                    )
                elif link == "sll":
                    frame = struct.pack("!HHH8sH", 0, 1, 6, b"\x00\x11\x22\x33\x44\x55\0\0", 0x0800) + piece
                else:
                    frame = piece
                writer.writepkt(frame, ts=t)


@pytest.mark.parametrize(("link", "nano", "mtu"), [("ether", False, None), ("sll", True, None), ("raw", False, 576)])
def test_reads_pcap_as_tcpdump_writes_it(tmp_path, link, nano, mtu):
    path = tmp_path / "motive.pcap"
    session = motive_session()
    write_pcap(path, session, link, nano, mtu)
    capture = read_capture(path)
    assert capture.server == MOTIVE
    assert [f.data for f in capture.frames] == [d for *_, d in session[-N_FRAMES:]]
    assert capture.frames[1].t - capture.frames[0].t == pytest.approx(1 / 120, abs=2e-6)
    assert all(d.dst[1] != 5353 for d in capture.datagrams), "mDNS is not NatNet"
    assert capture.responses()[b"FrameRate\0"] == pc.packet(3, pc.f32(120.0))
    frame = natnet.decode_frame(natnet.decode_header(capture.frames[-1].data)[1], (3, 0))
    assert frame.frame_number == 1000 + N_FRAMES - 1 and frame.end_tag == 0


def test_mocap_record_writes_pcapng_that_replays(tmp_path):
    """The fake server's session recorded by the client's hook (what mocap-record does), then replayed."""
    path = tmp_path / "session.pcapng"
    got: list = []
    with FakeNatNetServer(CircleSource(2), command_port=0, version=(4, 2), rate_hz=120) as server:
        with CaptureWriter(path) as writer, NatNetClient(command_port=server.command_port, on_packet=writer.hook) as c:
            c.connect()
            c.request("FrameRate")
            c.model_definitions()
            c.start(lambda f, ns: got.append(f.frame_number))
            time.sleep(0.5)
        written = writer.count
    with open(path, "rb") as f:  # standard pcapng: dpkt's plain reader takes it
        assert sum(1 for _ in dpkt.pcapng.Reader(f)) == written
    capture = read_capture(path)
    assert len(capture.datagrams) == written
    numbers = [natnet.decode_frame(natnet.decode_header(f.data)[1], (4, 2)).frame_number for f in capture.frames]
    assert len(got) >= 30
    start = numbers.index(got[0])  # frames that came before start() are in the capture too
    assert numbers[start : start + len(got)] == got
    assert all(b.t >= a.t for a, b in zip(capture.datagrams, capture.datagrams[1:], strict=False))

    replayed: list = []
    with ReplayNatNetServer(capture, command_port=0, lead_s=0.2) as replay:
        with NatNetClient(command_port=replay.command_port) as client:
            info = client.connect()
            assert info.name == "tello-fleet fake-mocap" and info.version == (4, 2)
            assert client.model_definitions() == {1: "tello1", 2: "tello2"}
            client.start(lambda f, ns: replayed.append(f.frame_number))
            deadline = time.monotonic() + 10
            while not replay.finished and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.1)
    assert replayed == numbers


def test_reads_a_wireshark_pcapng_of_two_interfaces_and_two_sections(tmp_path):
    """Wireshark on two interfaces (Ethernet with nanosecond stamps, Npcap's loopback with microsecond ones: Motive
    and a client on one PC), and a second section after it (`cat a.pcapng b.pcapng`), written by dpkt's writer."""
    session = motive_session()
    half = len(session) - N_FRAMES // 2
    ns = dpkt.pcapng.PcapngOptionLE(code=dpkt.pcapng.PCAPNG_OPT_IF_TSRESOL, data=b"\x09")
    end = dpkt.pcapng.PcapngOptionLE(code=dpkt.pcapng.PCAPNG_OPT_ENDOFOPT)
    ether = dpkt.pcapng.InterfaceDescriptionBlockLE(linktype=dpkt.pcap.DLT_EN10MB, snaplen=65535, opts=[ns, end])
    loop = dpkt.pcapng.InterfaceDescriptionBlockLE(linktype=dpkt.pcap.DLT_NULL, snaplen=65535)
    path = tmp_path / "wireshark.pcapng"
    with open(path, "wb") as f:
        writer = dpkt.pcapng.Writer(f, idb=[ether, loop])
        for n, (t, src, dst, data) in enumerate(session[:half]):
            ip = _ipv4(src, dst, data, ident=n + 1)
            if n % 2:  # the loopback: 4-byte address family, microseconds
                frame, iface, stamp = bytes(dpkt.loopback.Loopback(family=socket.AF_INET, data=ip)), 1, round(t * 1e6)
            else:
                frame = bytes(dpkt.ethernet.Ethernet(type=dpkt.ethernet.ETH_TYPE_IP, data=ip))
                iface, stamp = 0, round(t * 1e9)
            epb = dpkt.pcapng.EnhancedPacketBlockLE(
                iface_id=iface, ts_high=stamp >> 32, ts_low=stamp & 0xFFFFFFFF, caplen=len(frame), pkt_len=len(frame)
            )
            epb.pkt_data = frame
            writer.writepkt(epb)
        second = dpkt.pcapng.Writer(f, linktype=dpkt.pcap.DLT_EN10MB)  # a new section: its own interface 0
        for n, (t, src, dst, data) in enumerate(session[half:], half):
            second.writepkt(
                bytes(dpkt.ethernet.Ethernet(type=dpkt.ethernet.ETH_TYPE_IP, data=_ipv4(src, dst, data, n))), ts=t
            )
    capture = read_capture(path)
    assert capture.server == MOTIVE
    assert [f.data for f in capture.frames] == [d for *_, d in session[-N_FRAMES:]]
    times = [f.t for f in capture.frames]
    assert times == pytest.approx([t for t, *_ in session[-N_FRAMES:]], abs=1.5e-6)
    assert capture.responses()[b"FrameRate\0"] == pc.packet(3, pc.f32(120.0))


class TimedReplay(ReplayNatNetServer):
    """Notes when each frame goes to the socket (the test's own receive times depend on its scheduling)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.sent_at: list[float] = []

    def _send_frame(self, packet, targets, sock):
        self.sent_at.append(time.monotonic())
        super()._send_frame(packet, targets, sock)


def test_replay_answers_from_the_capture_at_recorded_timing(tmp_path):
    path = tmp_path / "motive.pcap"
    session = motive_session()
    write_pcap(path, session)
    capture = read_capture(path)
    raw: list = []
    with TimedReplay(capture, command_port=0, lead_s=0.2) as replay:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.settimeout(2.0)
            port = ("127.0.0.1", replay.command_port)

            def ask(datagram):
                sock.sendto(datagram, port)
                while True:
                    reply = sock.recv(65536)
                    if reply[:2] != b"\x07\x00":
                        return reply
                    raw.append((time.monotonic(), reply))

            info = natnet.decode_server_info(natnet.decode_header(ask(pc.packet(0, b"")))[1])
            assert (info.name, info.app_version, info.natnet_version, info.clock_frequency) == (
                "Motive",
                (2, 1, 0, 0),
                (3, 0, 0, 0),
                3312787,
            )
            assert not info.is_multicast, "the connection fields say where the replay streams"
            assert ask(pc.packet(4, b"")) == session[9][3]  # the captured NAT_MODELDEF, byte for byte
            assert ask(pc.request("FrameRate")) == pc.packet(3, pc.f32(120.0))
            assert ask(pc.packet(2, b"service20,-1,\x00\x8f\xfe\x01\x00\xc3\x28\x07\x00")) == session[3][3]
            assert ask(pc.request("TestRequest")) == session[7][3]
            assert ask(pc.request("AnalogSamplesPerMocapFrame")) == pc.packet(3, pc.i32(0))  # not in the capture
            while len(raw) < N_FRAMES:
                raw.append((time.monotonic(), sock.recv(65536)))
    assert [r for _, r in raw] == [d for *_, d in session[-N_FRAMES:]]
    due = [replay._start + (f.t - capture.frames[0].t) for f in capture.frames]
    late = [t - d for t, d in zip(replay.sent_at, due, strict=False)]
    assert len(late) == N_FRAMES and min(late) >= 0, "no frame before its recorded time"
    assert max(late) < 1.0, "none far behind it (a loaded machine delays some)"


def test_replay_loops(tmp_path):
    path = tmp_path / "motive.pcap"
    write_pcap(path, motive_session()[:3] + motive_session()[-10:])
    capture = read_capture(path)
    numbers: list = []
    with ReplayNatNetServer(capture, command_port=0, loop=True, lead_s=0.2) as replay:
        with NatNetClient(command_port=replay.command_port) as client:
            client.connect()
            client.start(lambda f, ns: numbers.append(f.frame_number))
            deadline = time.monotonic() + 5
            while len(numbers) < 25 and time.monotonic() < deadline:
                time.sleep(0.02)
    assert numbers[:25] == (list(range(1050, 1060)) * 3)[:25]
    assert not replay.finished


def _bad_files(tmp_path):
    good = tmp_path / "good.pcap"
    write_pcap(good, motive_session())
    data = good.read_bytes()
    (tmp_path / "text.pcapng").write_text("this is not a capture\n" * 20)
    (tmp_path / "cut.pcap").write_bytes(data[: len(data) - 50])
    (tmp_path / "cut-header.pcap").write_bytes(data[: len(data) - len(_frame(0)) - 62])
    no_natnet = tmp_path / "dns.pcap"
    write_pcap(no_natnet, [(T0, ("10.0.0.9", 40000), ("10.0.0.1", 53), b"\x12\x34\x01\x00" + b"\0" * 20)])
    snapped = tmp_path / "snap.pcap"
    with open(snapped, "wb") as f:
        writer = dpkt.pcap.Writer(f, snaplen=96, linktype=dpkt.pcap.DLT_EN10MB)
        ip = _ipv4(MOTIVE, CLIENT, _frame(0))
        writer.writepkt(bytes(dpkt.ethernet.Ethernet(type=dpkt.ethernet.ETH_TYPE_IP, data=ip))[:96], ts=T0)
    return [
        ("text.pcapng", "not a pcap or pcapng capture"),
        ("cut.pcap", "truncated"),
        ("cut-header.pcap", "cut short"),
        ("dns.pcap", "no NatNet frames"),
        ("snap.pcap", "cut short"),
        ("missing.pcap", "cannot read"),
    ]


def test_bad_captures_are_refused_naming_file_and_reason(tmp_path):
    for name, reason in _bad_files(tmp_path):
        with pytest.raises(MocapInputError, match=reason) as info:
            read_capture(tmp_path / name)
        assert str(info.value).count(str(tmp_path / name)) == 1 and "\n" not in str(info.value)


@pytest.mark.parametrize("kind", ["pcap", "pcapng"])
def test_damaged_captures_are_read_or_refused_in_one_line(tmp_path, kind):
    """A capture cut anywhere or with bytes flipped (seeded, 400 files): read, or one MocapInputError naming it."""
    good = tmp_path / f"good.{kind}"
    session = motive_session()
    if kind == "pcap":
        write_pcap(good, session, mtu=576)
    else:
        with open(good, "wb") as f:
            writer = dpkt.pcapng.Writer(f, linktype=dpkt.pcap.DLT_EN10MB)
            for n, (t, src, dst, data) in enumerate(session):
                ip = _ipv4(src, dst, data, ident=n + 1)
                writer.writepkt(bytes(dpkt.ethernet.Ethernet(type=dpkt.ethernet.ETH_TYPE_IP, data=ip)), ts=t)
    data = good.read_bytes()
    rng = random.Random(kind)
    blobs = [data[: rng.randrange(len(data))] for _ in range(100)]
    for _ in range(300):
        blob = bytearray(data)
        for _ in range(rng.randint(1, 8)):
            blob[rng.randrange(len(blob))] = rng.randrange(256)
        blobs.append(bytes(blob))
    path, refused = tmp_path / f"damaged.{kind}", []
    for blob in blobs:
        path.write_bytes(blob)
        try:
            read_capture(path)
        except MocapInputError as exc:
            refused.append(len(blob) < len(data))
            assert str(path) in str(exc) and "\n" not in str(exc)
    # most cuts end inside a packet (refused); one between two records, or a fragmented datagram's last pieces
    # lost, leaves whole packets before it (read). Flipped bytes in frames' payloads are read as they are.
    assert refused.count(True) >= 80 and 0 < refused.count(False) < 300


def test_fake_mocap_replay_of_a_bad_capture_is_one_line_and_exit_2(tmp_path):
    for name, reason in _bad_files(tmp_path):
        proc = subprocess.run(
            [sys.executable, "-m", "fleet.cli", "fake-mocap", "--replay", str(tmp_path / name), "--command-port", "0"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 2, (name, proc.stderr)
        lines = proc.stderr.splitlines()
        assert len(lines) == 1 and str(tmp_path / name) in lines[0] and reason in lines[0], (name, proc.stderr)


def test_fake_mocap_replay_streams_the_capture_and_ends_with_it(tmp_path):
    path = tmp_path / "motive.pcap"
    write_pcap(path, motive_session())
    proc = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "fake-mocap", "--replay", str(path), "--command-port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()  # type: ignore[union-attr]
        assert f"replaying {path} ({N_FRAMES} frames at 120 Hz, Motive NatNet 3.0) unicast" in line, line
        port = int(line.rsplit("command_port=", 1)[1].split()[0])
        frames: list = []
        with NatNetClient(command_port=port) as client:
            assert client.connect().version == (3, 0)
            assert client.model_definitions() == {1: "tello1"}
            client.start(lambda f, ns: frames.append(f.frame_number))
            out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert f"replay done, {N_FRAMES} frames sent" in out
    assert frames == list(range(1000, 1000 + N_FRAMES))


def test_mocap_record_from_a_silent_server_is_one_line(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "fleet.cli",
                "mocap-record",
                "--out",
                str(tmp_path / "x.pcapng"),
                "--command-port",
                str(silent.getsockname()[1]),
                "--timeout",
                "0.6",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 1
    assert proc.stderr.count("\n") == 1 and "no NAT_SERVERINFO" in proc.stderr, proc.stderr

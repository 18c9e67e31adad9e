"""NatNet packet captures: write what a client sent and received as pcapng, read the NatNet traffic of a pcap or
pcapng file as tcpdump or Wireshark write it (dpkt does pcap and the protocol layers, python-pcapng reads pcapng:
dpkt's pcapng reader takes every packet for one of the file's first interface, so a Wireshark capture on two
interfaces, e.g. Ethernet and Npcap's loopback, lost the second's packets to the first's link type).

Written captures hold each datagram as Ethernet/IPv4/UDP with its wall-clock time, so Wireshark and tcpdump read
them. Reading takes Ethernet (VLAN too), raw IPv4, Linux cooked (SLL, SLL2) and BSD loopback link types and
reassembles IPv4 fragments (Motive's large frames are fragmented on the wire). A datagram is NatNet when one of
its ports is NatNet's (1510, 1511) or its endpoint is a server that answered NAT_SERVERINFO in the capture.
A file that is not pcap/pcapng, is cut short, or holds no NatNet frames is a MocapInputError naming it and why.
"""

from __future__ import annotations

import socket
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import dpkt
import pcapng

from mocap import natnet
from mocap.errors import MocapInputError

Address = tuple[str, int]
NATNET_PORTS = (natnet.DEFAULT_COMMAND_PORT, natnet.DEFAULT_DATA_PORT)
_SNAPLEN = 262144  # tcpdump's default: no datagram is cut
_LINK_LOOP = (dpkt.pcap.DLT_NULL, dpkt.pcap.DLT_LOOP)
_LINK_RAW = (dpkt.pcap.DLT_RAW, 14, 101)  # DLT_RAW differs between platforms; 101 is LINKTYPE_RAW
_LINK_SLL2 = 276
_PCAPNG_MAGIC = b"\x0a\x0d\x0d\x0a"  # a section header block opens every pcapng file


class CaptureWriter:
    """Appends datagrams to a new pcapng file (thread-safe: a client sends and receives on two threads)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._file: BinaryIO = open(self.path, "wb")  # closed by close()
        except OSError as exc:
            raise MocapInputError(f"{self.path}: cannot write the capture: {exc.strerror}") from None
        self._writer = dpkt.pcapng.Writer(self._file, snaplen=_SNAPLEN, linktype=dpkt.pcap.DLT_EN10MB)
        self._lock = threading.Lock()
        self.count = 0

    def write(self, data: bytes, src: Address, dst: Address, wall_ns: int) -> None:
        """One UDP datagram from `src` to `dst` at `wall_ns` [ns since the epoch]."""
        udp = dpkt.udp.UDP(sport=src[1], dport=dst[1], data=bytes(data), ulen=8 + len(data))
        ip = dpkt.ip.IP(
            src=socket.inet_aton(src[0]), dst=socket.inet_aton(dst[0]), p=dpkt.ip.IP_PROTO_UDP, ttl=64, data=udp
        )
        frame = dpkt.ethernet.Ethernet(
            src=b"\x02\0\0\0\0\x01", dst=b"\x02\0\0\0\0\x02", type=dpkt.ethernet.ETH_TYPE_IP, data=ip
        )
        with self._lock:
            if not self._file.closed:
                self._writer.writepkt(bytes(frame), ts=wall_ns / 1e9)
                self.count += 1

    def hook(self, sent: bool, data: bytes, src: Address, dst: Address, wall_ns: int) -> None:
        """A mocap.client.NatNetClient on_packet hook."""
        self.write(data, src, dst, wall_ns)

    def close(self) -> None:
        with self._lock:
            self._file.close()

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class Datagram:
    """One UDP datagram of a capture: capture time [s], source and destination, payload."""

    t: float
    src: Address
    dst: Address
    data: bytes

    @property
    def message_id(self) -> int:
        return struct.unpack_from("<H", self.data)[0] if len(self.data) >= 2 else -1


@dataclass(frozen=True)
class Capture:
    """The NatNet traffic of a capture file, in capture order."""

    path: Path
    datagrams: tuple[Datagram, ...]
    server: Address | None  # the command endpoint that answered NAT_SERVERINFO, if one did
    frames: tuple[Datagram, ...] = field(default=())  # NAT_FRAMEOFDATA from the server, in order

    def first(self, message_id: int) -> Datagram | None:
        """The first datagram with this message id (e.g. the server's NAT_SERVERINFO)."""
        return next((d for d in self.datagrams if d.message_id == message_id), None)

    def responses(self) -> dict[bytes, bytes]:
        """NAT_REQUEST payload -> the server's reply to it (NAT_RESPONSE or NAT_UNRECOGNIZED_REQUEST), as captured."""
        answers: dict[bytes, bytes] = {}
        asked: dict[Address, bytes] = {}
        for d in self.datagrams:
            if d.message_id == natnet.NAT_REQUEST:
                asked[d.src] = d.data[4:]
            elif d.message_id in (natnet.NAT_RESPONSE, natnet.NAT_UNRECOGNIZED_REQUEST) and d.dst in asked:
                answers.setdefault(asked.pop(d.dst), d.data)
        return answers


def _ipv4(datalink: int, buf: bytes) -> dpkt.ip.IP | None:
    """The IPv4 packet a link-layer frame carries, None for anything else."""
    if datalink == dpkt.pcap.DLT_EN10MB:
        inner = dpkt.ethernet.Ethernet(buf).data
    elif datalink in _LINK_RAW:
        inner = dpkt.ip.IP(buf) if buf[:1] and buf[0] >> 4 == 4 else None
    elif datalink == dpkt.pcap.DLT_LINUX_SLL:
        inner = dpkt.sll.SLL(buf).data
    elif datalink == _LINK_SLL2:
        inner = dpkt.sll2.SLL2(buf).data
    elif datalink in _LINK_LOOP:
        inner = dpkt.loopback.Loopback(buf).data
    else:
        raise MocapInputError(f"link type {datalink} is not one of Ethernet, raw IP, Linux cooked or loopback")
    return inner if isinstance(inner, dpkt.ip.IP) else None


class _Fragments:
    """IPv4 reassembly: the whole datagram once its last fragment and every byte before it arrived."""

    def __init__(self) -> None:
        self._parts: dict[tuple[bytes, bytes, int, int], dict[int, bytes]] = {}
        self._ends: dict[tuple[bytes, bytes, int, int], int] = {}

    def add(self, ip: dpkt.ip.IP, body: bytes) -> bytes | None:
        key = (ip.src, ip.dst, ip.id, ip.p)
        parts = self._parts.setdefault(key, {})
        parts[ip.offset] = body
        if not ip.mf:
            self._ends[key] = ip.offset + len(body)
        end = self._ends.get(key)
        if end is None:
            return None
        whole, at = b"", 0
        while at < end and at in parts:
            whole += parts[at]
            at += len(parts[at])
        if at < end:
            return None
        del self._parts[key], self._ends[key]
        return whole


def _udp_datagrams(path: Path) -> Iterator[Datagram]:
    try:
        f = open(path, "rb")  # closed below
    except OSError as exc:
        raise MocapInputError(f"{path}: cannot read the capture: {exc.strerror}") from None
    with f:
        records = _records(path, f)
        fragments = _Fragments()
        n = 0
        try:
            for n, (ts, link, buf) in enumerate(records, 1):
                try:
                    ip = _ipv4(link, buf)
                except MocapInputError as exc:  # a link type not read here
                    raise MocapInputError(f"{path}: packet {n}: {exc}") from None
                except dpkt.NeedData:
                    raise MocapInputError(
                        f"{path}: packet {n} is cut short ({len(buf)} bytes captured): a truncated "
                        "capture or a small snap length"
                    ) from None
                except (dpkt.UnpackError, struct.error, IndexError):
                    ip = None
                if ip is None:
                    continue
                if len(buf) < ip.len or len(ip) < ip.len:  # the record ends before the IP packet does
                    raise MocapInputError(
                        f"{path}: packet {n} is cut short ({len(buf)} bytes captured of an IP "
                        f"packet of {ip.len}): a truncated capture or a small snap length"
                    )
                if ip.p != dpkt.ip.IP_PROTO_UDP:
                    continue
                body = bytes(ip.data) if not (ip.mf or ip.offset) else fragments.add(ip, bytes(ip.data))
                if body is None or len(body) < 8:
                    continue
                sport, dport, ulen = struct.unpack_from("!HHH", body)
                if ulen > len(body) or ulen < 8:
                    raise MocapInputError(f"{path}: packet {n}: UDP length {ulen} with {len(body)} bytes")
                src, dst = (socket.inet_ntoa(ip.src), sport), (socket.inet_ntoa(ip.dst), dport)
                yield Datagram(float(ts), src, dst, body[8:ulen])
        except MocapInputError:
            raise  # named already
        except (dpkt.NeedData, dpkt.UnpackError, struct.error, ValueError, pcapng.exceptions.PcapngException) as exc:
            reason = str(exc) or type(exc).__name__
            raise MocapInputError(f"{path}: truncated or damaged after packet {n} ({reason})") from None


def _records(path: Path, f: BinaryIO) -> Iterator[tuple[float, int, bytes]]:
    """(time [s], link type, link-layer frame) of each packet of a pcap or pcapng file; MocapInputError now for
    a file that is neither."""
    magic = f.read(4)
    f.seek(0)
    if magic == _PCAPNG_MAGIC:
        return _pcapng_records(f)
    try:
        reader = dpkt.pcap.Reader(f)
    except (ValueError, dpkt.UnpackError, struct.error) as exc:
        raise MocapInputError(f"{path}: not a pcap or pcapng capture ({exc})") from None
    link = reader.datalink()
    return ((ts, link, buf) for ts, buf in reader)


def _pcapng_records(f: BinaryIO) -> Iterator[tuple[float, int, bytes]]:
    """Packets of every section and interface, each with its interface's link type and time resolution. A simple
    packet block carries no time: it takes the packet's before it (0 for a first)."""
    t = 0.0
    blocks = iter(pcapng.FileScanner(f))
    while True:
        try:
            block: Any = next(blocks, None)
            if block is None:
                return
            if not isinstance(block, pcapng.blocks.BasePacketBlock):
                continue
            iface = getattr(block, "interface_id", 0)  # a simple packet block's is the first
            if iface not in block.section.interfaces:
                raise ValueError(f"a packet of interface {iface}, which its section does not describe")
            if not isinstance(block, pcapng.blocks.SimplePacket):
                t = block.timestamp + block.interface.options.get("if_tsoffset", 0)
            record = t, int(block.interface.link_type), bytes(block.packet_data)
        except (ValueError, pcapng.exceptions.PcapngException):
            raise
        except Exception as exc:  # noqa: BLE001 -- python-pcapng's decoders fail in many ways on a damaged block
            raise ValueError(f"a damaged block: {type(exc).__name__} {exc}") from None
        yield record


def _server_info(d: Datagram) -> natnet.ServerInfo | None:
    try:
        message_id, payload = natnet.decode_header(d.data)
        return natnet.decode_server_info(payload) if message_id == natnet.NAT_SERVERINFO else None
    except natnet.NatNetDecodeError:
        return None


def read_capture(path: str | Path) -> Capture:
    """The NatNet traffic of a pcap or pcapng file; MocapInputError naming the file and the reason when there is
    none or the file is not a whole capture."""
    path = Path(path)
    udp = list(_udp_datagrams(path))
    servers = {d.src for d in udp if d.message_id == natnet.NAT_SERVERINFO and _server_info(d) is not None}
    server = next((d.src for d in udp if d.src in servers), None)
    infos = [i for i in (_server_info(d) for d in udp if d.src in servers) if i is not None]
    data_ports = {i.data_port for i in infos} | set(NATNET_PORTS)
    natnet_traffic = tuple(
        d for d in udp if d.src in servers or d.dst in servers or d.src[1] in NATNET_PORTS or d.dst[1] in data_ports
    )
    frames = tuple(d for d in natnet_traffic if d.message_id == natnet.NAT_FRAMEOFDATA and d.dst not in servers)
    if not frames:
        raise MocapInputError(
            f"{path}: no NatNet frames of data in the capture ({len(udp)} UDP datagrams, "
            f"{len(natnet_traffic)} of them NatNet)"
        )
    return Capture(path, natnet_traffic, server, frames)

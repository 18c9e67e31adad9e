"""One parser per address concept (common.addresses), and the CLI and config paths that use it."""

from __future__ import annotations

import pytest

from common.addresses import AddressError, parse_address, parse_ip, parse_ipv4, parse_port
from planner.errors import InputError


@pytest.mark.parametrize(
    "text, default, expected",
    [
        ("192.168.10.1", 8889, ("192.168.10.1", 8889)),
        ("127.0.0.5:12001", None, ("127.0.0.5", 12001)),
        ("[::1]:8889", None, ("::1", 8889)),
        ("[fe80::1]", 8889, ("fe80::1", 8889)),
        ("::1", 8889, ("::1", 8889)),
        ("127.0.0.1:65535", None, ("127.0.0.1", 65535)),
    ],
)
def test_addresses_parse(text, default, expected):
    assert parse_address(text, default) == expected


@pytest.mark.parametrize(
    "text, default, reason",
    [
        ("127.0.0.1:0", None, "port 0 is not within 1..65535"),
        ("127.0.0.1:65536", None, "port 65536 is not within 1..65535"),
        ("127.0.0.1:x", None, "port 'x' is not a number"),
        ("127.0.0.1:", None, "port '' is not a number"),
        ("127.0.0.1", None, "'127.0.0.1' must look like HOST:PORT"),
        ("tello.local:8889", None, "'tello.local' is not an IP address"),
        ("300.1.1.1", 8889, "'300.1.1.1' is not an IP address"),
        ("::1:8889x", 8889, "an IPv6 address with a port in brackets: [::1]:8889"),
        ("[::1]8889", None, "'[::1]8889' must look like [IPv6]:PORT"),
        ("[127.0.0.1]:80", None, "'127.0.0.1' is not an IPv6 address"),
    ],
)
def test_addresses_refuse_with_the_reason(text, default, reason):
    with pytest.raises(AddressError) as info:
        parse_address(text, default)
    assert reason in str(info.value)


def test_ip_versions_multicast_loopback_and_ports():
    assert parse_address("127.0.0.2:9", version=4) == ("127.0.0.2", 9)
    with pytest.raises(AddressError, match="'::1' is not an IPv4 address"):
        parse_address("[::1]:9", version=4)
    assert parse_ipv4("239.255.42.99", multicast=True) == "239.255.42.99"
    with pytest.raises(AddressError, match=r"is not a multicast address \(224.0.0.0/4\)"):
        parse_ipv4("10.0.0.1", multicast=True)
    assert parse_ip("127.3.4.5", loopback=True) and parse_ip("::1", loopback=True)
    with pytest.raises(AddressError, match="not a loopback address"):
        parse_ip("10.1.2.3", loopback=True)
    assert parse_port("80") == 80 and parse_port(65535) == 65535
    for bad in (0, 70000, True, "8o"):
        with pytest.raises(AddressError):
            parse_port(bad)


def test_every_caller_uses_the_one_parser():
    from fleet.commands._options import parse_address as planner_address
    from fleet.commands.calibrate import parse_address as calibrate_address
    from fleet.hub.config import FieldError, MocapConfig
    from fleet.hub.config import parse_address as config_address
    from fleet.node.rc_sender import RcSender
    from mocap.natnet import parse_ipv4 as natnet_ipv4

    # calibrate split IPv6 at its first colon and never range-checked the port
    assert calibrate_address("[::1]:9000") == ("::1", 9000)
    with pytest.raises(InputError, match="--address must be IP.*port 70000 is not within 1..65535"):
        calibrate_address("127.0.0.1:70000")
    assert planner_address("[::1]:12001") == ("::1", 12001)
    with pytest.raises(InputError, match="drone address '127.0.0.1:0'.*port 0 is not within"):
        planner_address("127.0.0.1:0")
    assert config_address("127.0.0.2") == ("127.0.0.2", 8889)
    with pytest.raises(FieldError, match="'::1' is not an IPv4 address"):
        config_address("[::1]:8889")  # djitellopy's Tello is IPv4
    with pytest.raises(FieldError, match="'10.0.0.1' is not a multicast address"):
        MocapConfig(multicast_group="10.0.0.1")
    with pytest.raises(InputError, match="server_ip must be an IPv4 address: 'localhost' is not an IPv4 address"):
        natnet_ipv4("localhost", "server_ip")
    with pytest.raises(InputError, match="RcSender address .*port 0 is not within"):
        RcSender(("127.0.0.1", 0))

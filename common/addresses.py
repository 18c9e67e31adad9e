"""Addresses, parsed one way everywhere: an IP address (IPv4 where the protocol needs it) and HOST:PORT.

Errors are AddressError (a ValueError) whose message says what is wrong with the text; callers put the culprit
(the option, the config key) in front.
"""

from __future__ import annotations

import ipaddress


class AddressError(ValueError):
    """A text that is not the address asked for."""


def parse_port(value: int | str) -> int:
    """A UDP/TCP port 1..65535 (an int, or the digits of one)."""
    if isinstance(value, str):
        if not value.isdigit():
            raise AddressError(f"port {value!r} is not a number")
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 65535:
        raise AddressError(f"port {value!r} is not within 1..65535")
    return value


def parse_ip(text: str, *, version: int | None = None, multicast: bool = False, loopback: bool = False) -> str:
    """`text` if it is an IP address literal (of `version` 4 or 6 when given; multicast or loopback when asked)."""
    try:
        address = ipaddress.ip_address(text)
    except ValueError:
        kind = {4: "an IPv4", 6: "an IPv6"}.get(version, "an IP")  # type: ignore[arg-type]
        raise AddressError(f"{text!r} is not {kind} address") from None
    if version is not None and address.version != version:
        raise AddressError(f"{text!r} is not an IPv{version} address")
    if multicast and not address.is_multicast:
        raise AddressError(
            f"{text!r} is not a multicast address ({'224.0.0.0/4' if address.version == 4 else 'ff00::/8'})"
        )
    if loopback and not address.is_loopback:
        raise AddressError(f"{text!r} is not a loopback address")
    return text


def parse_ipv4(text: str, *, multicast: bool = False, loopback: bool = False) -> str:
    """`text` if it is an IPv4 address (multicast or loopback when asked)."""
    return parse_ip(text, version=4, multicast=multicast, loopback=loopback)


def parse_address(text: str, default_port: int | None = None, *, version: int | None = None) -> tuple[str, int]:
    """'HOST:PORT', '[IPv6]:PORT', or HOST / IPv6 / '[IPv6]' alone when there is a default port → (host, port).

    HOST is an IP literal (of `version` when given); the port is range-checked."""
    if text.startswith("["):
        host, sep, rest = text[1:].partition("]")
        if not sep or (rest and not rest.startswith(":")):
            raise AddressError(f"{text!r} must look like [IPv6]:PORT")
        parse_ip(host, version=6)
        port_text = rest[1:] if rest else None
    elif text.count(":") > 1:  # a bare IPv6 address: its port would be ambiguous
        host, port_text = text, None
        try:
            parse_ip(host, version=6)
        except AddressError:
            raise AddressError(
                f"{text!r} must look like HOST:PORT (an IPv6 address with a port in brackets: [::1]:8889)"
            ) from None
    else:
        host, sep, port_text = text.partition(":")
        port_text = port_text if sep else None
    if version is not None or ":" not in host:
        parse_ip(host, version=version)
    if port_text is None:
        if default_port is None:
            raise AddressError(f"{text!r} must look like HOST:PORT")
        return host, parse_port(default_port)
    return host, parse_port(port_text)

"""Argument types shared by the subcommands: each rejects bad values with a message naming the option.

parse_address reads an option's value in a run function (or a replay's recorded arguments) and
raise InputError (the CLI's one line and exit 2).
"""

from __future__ import annotations

import argparse

from planner.errors import InputError


def _whole(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"must be {'positive' if minimum == 1 else 'zero or more'}, got {value}")
    return value


def positive_int(text: str) -> int:
    return _whole(text, 1)


def nonnegative_int(text: str) -> int:
    return _whole(text, 0)


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be positive and finite, got {text}")
    return value


def parse_address(text: str, default_port: int = 8889) -> tuple[str, int]:
    """'HOST[:PORT]' → (host, port) (common.addresses); InputError naming the text."""
    from common.addresses import AddressError, parse_address

    try:
        return parse_address(text, default_port)
    except AddressError as exc:
        raise InputError(f"drone address {text!r} must look like HOST[:PORT]: {exc}") from None

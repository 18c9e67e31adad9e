"""Drone modes as the manager tracks them, with the one-byte code it publishes and the allowed transitions.

A mode changes only along TRANSITIONS (staying in a mode is always allowed); anything else is a bug in the
caller and raises TransitionError. HOVER is a failsafe hold (sticks at zero), PLANNER is flight under
planner control, LOST means the drone stopped answering, EMERGENCY means its motors were cut.
"""

from __future__ import annotations

import enum

from planner.errors import InputError


class Mode(enum.IntEnum):
    """A drone's mode; the value is the byte published on fleet/mode/<drone>."""

    DISCONNECTED = 0
    CONNECTED = 1
    TAKING_OFF = 2
    PLANNER = 3
    HOVER = 4
    LANDING = 5
    LANDED = 6
    LOST = 7
    EMERGENCY = 8

    @property
    def airborne(self) -> bool:
        """In the air (as far as the manager knows): taking off, under planner control, hovering or landing."""
        return self in _AIRBORNE

    def encode(self) -> bytes:
        """The one-byte code."""
        return bytes([self.value])

    @classmethod
    def decode(cls, payload: bytes) -> Mode:
        """A mode from its one-byte code; InputError naming the byte if it is not one."""
        data = bytes(payload)
        if len(data) != 1:
            raise InputError(f"mode message must be 1 byte, got {len(data)}")
        try:
            return cls(data[0])
        except ValueError:
            raise InputError(f"mode code {data[0]} is not one of {[m.value for m in cls]}") from None


_AIRBORNE = frozenset({Mode.TAKING_OFF, Mode.PLANNER, Mode.HOVER, Mode.LANDING})

_M = Mode
TRANSITIONS: dict[Mode, frozenset[Mode]] = {
    _M.DISCONNECTED: frozenset({_M.CONNECTED}),
    _M.CONNECTED: frozenset({_M.TAKING_OFF, _M.DISCONNECTED, _M.LOST, _M.EMERGENCY}),
    _M.TAKING_OFF: frozenset({_M.PLANNER, _M.HOVER, _M.LANDING, _M.LOST, _M.EMERGENCY}),
    _M.PLANNER: frozenset({_M.HOVER, _M.LANDING, _M.LOST, _M.EMERGENCY}),
    _M.HOVER: frozenset({_M.PLANNER, _M.LANDING, _M.LOST, _M.EMERGENCY}),
    _M.LANDING: frozenset({_M.LANDED, _M.LOST, _M.EMERGENCY}),
    _M.LANDED: frozenset({_M.TAKING_OFF, _M.CONNECTED, _M.DISCONNECTED, _M.LOST}),
    # a lost drone that answers again: land it if it may still fly, else it is back on the ground
    _M.LOST: frozenset({_M.LANDING, _M.CONNECTED, _M.EMERGENCY, _M.DISCONNECTED}),
    _M.EMERGENCY: frozenset({_M.DISCONNECTED}),  # motors cut: only a reboot (reconnect) brings it back
}


class TransitionError(RuntimeError):
    """A mode change not in TRANSITIONS."""


def transition(current: Mode, new: Mode, drone: str = "") -> Mode:
    """`new` if current → new is allowed (or new == current), else TransitionError naming the drone."""
    if new != current and new not in TRANSITIONS[current]:
        who = f"drone {drone!r}: " if drone else ""
        allowed = ", ".join(m.name for m in sorted(TRANSITIONS[current]))
        raise TransitionError(f"{who}mode {current.name} cannot change to {new.name} (allowed: {allowed})")
    return new

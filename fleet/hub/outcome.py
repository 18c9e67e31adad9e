"""What a flight ended as, pure: the outcome, its exit code and who cut the mission short, and why.

`fly` and `dryrun` exit with `Outcome.code` and write it to summary.json (`outcome`, `exit_code`, `aborts`).
Exit 0 only for a completed mission: every step flown, no drone landed early by a failsafe or the manager, no
collision, every drone confirmed on the ground. When several apply, the first of this order wins: refused,
not landed, collision, interrupted, aborted.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass


class Outcome(enum.Enum):
    """An outcome and its exit code."""

    COMPLETED = 0
    COLLISION = 1
    REFUSED = 3
    NOT_LANDED = 4
    ABORTED = 5
    INTERRUPTED = 130

    @property
    def code(self) -> int:
        return int(self.value)

    @property
    def label(self) -> str:
        return self.name.lower().replace("_", " ")


BAD_INPUT = 2  # the CLI's own code for bad input (planner.errors.InputError): nothing started
EXIT_CODES = (
    (Outcome.COMPLETED.code, "completed: every step flown, every drone landed by the mission, no collision"),
    (Outcome.COLLISION.code, "collision: two drones closer than 0.2 m in the mocap (the pairs in summary.json)"),
    (BAD_INPUT, "bad input: a config, argument or file refused, one line naming it; nothing started"),
    (Outcome.REFUSED.code, "refused before take-off: a pre-flight check failed (the table names it); nothing flew"),
    (Outcome.NOT_LANDED.code, "a drone not confirmed landed (the last line names each)"),
    (Outcome.ABORTED.code, "aborted: a failsafe or the manager ended some drone's flight early (aborts: who, why)"),
    (Outcome.INTERRUPTED.code, "interrupted: Ctrl-C / SIGTERM landed every drone"),
)


def exit_code_table() -> str:
    """The exit codes, one a line, for --help and the README."""
    return "\n".join(f"  {code:>3}  {text}" for code, text in EXIT_CODES)


@dataclass(frozen=True)
class Abort:
    """Who ended a drone's flight (or every drone's: drone None) before the mission did, why, and when.

    by: 'failsafe' (a rule of fleet.hub.failsafe), 'manager' (take-off, identity, its own stall, the mission's tail)
    or 'operator' (a signal); t_mission [s] (−1 before the take-off was done)."""

    by: str
    drone: str | None
    why: str
    t_mission: float

    def line(self) -> str:
        who = f"{self.drone}: " if self.drone else ""
        return f"{who}{self.why} (by the {self.by}, t = {self.t_mission:.1f} s)"


def outcome(
    *, refused: bool, not_landed: Sequence[str], collisions: int, interrupted: bool, aborts: Sequence[Abort]
) -> Outcome:
    """The outcome of a flight from what happened (module docstring: the first that applies wins)."""
    if refused:
        return Outcome.REFUSED
    if not_landed:
        return Outcome.NOT_LANDED
    if collisions:
        return Outcome.COLLISION
    if interrupted:
        return Outcome.INTERRUPTED
    if aborts:
        return Outcome.ABORTED
    return Outcome.COMPLETED


def report_line(label: str, code: int, aborts: Sequence[Abort], refusal: str = "") -> str:
    """'completed, exit 0', 'refused, exit 3: pre-flight FAIL: …' or 'aborted, exit 5: tello2: planner dead (by
    the failsafe, t = 3.1 s); …'."""
    why = [refusal] if refusal else [a.line() for a in aborts]
    return f"{label}, exit {code}" + (": " + "; ".join(why) if why else "")

"""The outcome of a flight (fleet.hub.outcome): which wins when several apply, the exit codes in `fly` and
`dryrun` --help, and the one line the CLIs print."""

from __future__ import annotations

import subprocess
import sys

import pytest

from fleet.hub.outcome import EXIT_CODES, Abort, Outcome, outcome, report_line

ABORT = Abort("failsafe", "tello2", "PLANNER → HOVER: planner dead: hover, land in 2 s", 3.14)
CLEAN = {"refused": False, "not_landed": [], "collisions": 0, "interrupted": False, "aborts": []}


@pytest.mark.parametrize(
    "changes, expected",
    [
        ({}, Outcome.COMPLETED),
        ({"aborts": [ABORT]}, Outcome.ABORTED),
        ({"aborts": [ABORT], "interrupted": True}, Outcome.INTERRUPTED),
        ({"aborts": [ABORT], "interrupted": True, "collisions": 2}, Outcome.COLLISION),
        ({"collisions": 1, "not_landed": ["tello3"]}, Outcome.NOT_LANDED),
        ({"refused": True, "interrupted": True}, Outcome.REFUSED),
    ],
)
def test_the_first_outcome_that_applies_wins(changes, expected):
    assert outcome(**{**CLEAN, **changes}) is expected


def test_only_a_completed_mission_exits_0():
    codes = [code for code, _ in EXIT_CODES]
    assert len(set(codes)) == len(codes) == len(Outcome) + 1  # every outcome and bad input (2), once each
    assert [o for o in Outcome if o.code == 0] == [Outcome.COMPLETED]
    assert {o.code for o in Outcome} <= set(codes)


def test_report_line_names_who_and_why():
    assert report_line("completed", 0, []) == "completed, exit 0"
    assert report_line("aborted", 5, [ABORT, Abort("manager", None, "stalled 3.0 s: land every drone", 8.0)]) == (
        "aborted, exit 5: tello2: PLANNER → HOVER: planner dead: hover, land in 2 s (by the failsafe, t = 3.1 s); "
        "stalled 3.0 s: land every drone (by the manager, t = 8.0 s)"
    )


@pytest.mark.parametrize("command", ["fly", "dryrun"])
def test_help_lists_every_exit_code(command):
    text = subprocess.run(
        [sys.executable, "-m", "fleet.cli", command, "--help"], capture_output=True, text=True, check=True
    ).stdout
    for code, what in EXIT_CODES:
        assert f"{code:>3}  {what}" in text, text

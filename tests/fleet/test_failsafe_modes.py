"""Drone modes: one-byte codes, the transition table, and the pre-flight pass/fail table."""

from __future__ import annotations

import math

import pytest

from fleet.hub.config import FailsafeConfig, Geofence
from fleet.hub.failsafe import DroneHealth, FleetHealth, format_table, preflight
from fleet.wire.modes import TRANSITIONS, Mode, TransitionError, transition
from planner.errors import InputError


def test_codes_round_trip_and_bad_codes_are_named():
    assert [m.encode() for m in Mode] == [bytes([i]) for i in range(9)]
    assert all(Mode.decode(m.encode()) is m for m in Mode)
    with pytest.raises(InputError, match="mode code 9 is not one of"):
        Mode.decode(b"\x09")
    with pytest.raises(InputError, match="must be 1 byte, got 2"):
        Mode.decode(b"\x01\x02")
    assert [m for m in Mode if m.airborne] == [Mode.TAKING_OFF, Mode.PLANNER, Mode.HOVER, Mode.LANDING]


def test_transition_table():
    assert set(TRANSITIONS) == set(Mode)
    assert transition(Mode.PLANNER, Mode.HOVER) is Mode.HOVER
    assert transition(Mode.LANDED, Mode.LANDED) is Mode.LANDED  # staying is always allowed
    for flying in (Mode.TAKING_OFF, Mode.PLANNER, Mode.HOVER, Mode.LANDING):
        assert {Mode.EMERGENCY, Mode.LOST} <= TRANSITIONS[flying]  # any flying drone can be cut or lost
    assert TRANSITIONS[Mode.EMERGENCY] == {Mode.DISCONNECTED}
    with pytest.raises(TransitionError, match="drone 'a': mode LANDED cannot change to PLANNER"):
        transition(Mode.LANDED, Mode.PLANNER, "a")
    with pytest.raises(TransitionError, match=r"\(allowed: DISCONNECTED\)$"):
        transition(Mode.EMERGENCY, Mode.TAKING_OFF)
    for a in Mode:
        for b in Mode:
            if a != b and b not in TRANSITIONS[a]:
                with pytest.raises(TransitionError):
                    transition(a, b)


CFG = FailsafeConfig()
FENCE = Geofence((-2.0, -2.0, -math.inf), (2.0, 2.0, 2.5))


def test_preflight_all_pass():
    health = FleetHealth({n: DroneHealth(position=(0.5 * i, 0.0, 0.0), battery_pct=90.0) for i, n in enumerate("ab")})
    results = preflight(health, 119.6, CFG, FENCE)
    assert len(results) == 1 + 2 * 5 and all(r.ok for r in results)
    table = format_table(results)
    lines = table.splitlines()
    assert lines[0].split() == ["CHECK", "VALUE", "LIMIT", "RESULT"]
    assert lines[1].split() == ["mocap", "rate", "119.6", "Hz", "80..140", "Hz", "pass"]
    assert lines[-1] == "pre-flight PASS: 11 checks"


def test_preflight_reports_each_failure():
    health = FleetHealth(
        {
            "a": DroneHealth(position=(0.0, 0.0, 0.0), battery_pct=39.0),  # battery below 40 %
            "b": DroneHealth(
                position=(3.0, 0.0, 0.0), tracked=False, pose_age_s=math.inf, planner_alive=False, link_age_s=2.0
            ),  # untracked (never), no planner, silent, battery unknown, outside
        }
    )
    results = {r.check: r for r in preflight(health, 60.0, CFG, FENCE)}
    failed = sorted(c for c, r in results.items() if not r.ok)
    assert failed == ["a battery", "b battery", "b in geofence", "b link", "b planner", "b tracked", "mocap rate"]
    assert results["a battery"].value == "39 %" and results["a battery"].limit == "≥ 40 %"
    assert results["b tracked"].value == "untracked, never" and results["b link"].value == "2.00 s ago"
    assert results["b battery"].value == "unknown" and results["mocap rate"].value == "60.0 Hz"
    assert preflight(health, math.nan, CFG)[0].value == "no frames"
    table = format_table(list(results.values()))
    assert table.splitlines()[-1].startswith("pre-flight FAIL: 7 of 11 checks failed (mocap rate, a battery, b link")
    assert sum(line.endswith("FAIL") for line in table.splitlines()) == 7

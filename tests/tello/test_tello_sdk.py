"""The Tello SDK text codec: every command round trip from one table, refusals naming the culprit, state strings."""

from __future__ import annotations

import pytest

from planner.errors import InputError
from tello.sdk import Command, StateReport, format_rc, parse_command, parse_state

ROUND_TRIPS = [
    (b"command", Command("command")),
    (b"takeoff", Command("takeoff")),
    (b"land", Command("land")),
    (b"emergency", Command("emergency")),
    (b"stop", Command("stop")),
    (b"keepalive", Command("keepalive")),
    (b"battery?", Command("battery?")),
    (b"speed?", Command("speed?")),
    (b"time?", Command("time?")),
    (b"sdk?", Command("sdk?")),
    (b"sn?", Command("sn?")),
    (b"rc -100 0 55 100", Command("rc", (-100, 0, 55, 100))),
    (b"forward 20", Command("forward", (20,))),
    (b"back 500", Command("back", (500,))),
    (b"up 30", Command("up", (30,))),
    (b"left 120", Command("left", (120,))),
    (b"cw 360", Command("cw", (360,))),
    (b"ccw 1", Command("ccw", (1,))),
    (b"go 100 -50 0 60", Command("go", (100, -50, 0, 60))),
    (b"speed 10", Command("speed", (10,))),
    (b"flip f", Command("flip", ("f",))),
]


@pytest.mark.parametrize(("wire", "cmd"), ROUND_TRIPS, ids=[w.decode() for w, _ in ROUND_TRIPS])
def test_tello_sdk_command_round_trip(wire: bytes, cmd: Command) -> None:
    assert parse_command(wire) == cmd
    assert cmd.encode() == wire


def test_tello_sdk_parse_tolerates_case_and_whitespace() -> None:
    assert parse_command(b"  RC 1 2 3 4\r\n") == Command("rc", (1, 2, 3, 4))
    assert format_rc(-7, 8, 0, 100) == b"rc -7 8 0 100"


REFUSALS = [
    (b"rc 0 101 0 0", "'b'=101 out of range"),
    (b"rc 0 0 0", "expected 4 argument"),
    (b"rc 0 0.5 0 0", "'b' must be an integer"),
    (b"forward 19", "'distance'=19 out of range 20..500"),
    (b"cw 361", "'angle'=361"),
    (b"speed 101", "'speed'=101"),
    (b"go 10 10 10 50", "all within"),
    (b"go 100 0 0 5", "'speed'=5"),
    (b"flip x", "direction"),
    (b"takeoff now", "takes no argument"),
    (b"jump", "unknown word 'jump'"),
    (b"", "empty"),
    (b"\xff\xfe", "not ASCII"),
    (b"x" * 2000, "exceeds"),
]


@pytest.mark.parametrize(("wire", "culprit"), REFUSALS, ids=[r[1] for r in REFUSALS])
def test_tello_sdk_refusals_name_the_culprit(wire: bytes, culprit: str) -> None:
    with pytest.raises(InputError, match=culprit):
        parse_command(wire)


def test_tello_sdk_state_round_trip_and_real_format() -> None:
    report = StateReport(
        pitch=-3,
        roll=2,
        yaw=-179,
        vgx=5,
        vgy=-1,
        vgz=0,
        tof=95,
        h=90,
        bat=87,
        baro=101.25,
        time=42,
        agx=-12.5,
        agy=3.0,
        agz=-998.0,
    )
    wire = report.encode()
    assert wire.startswith(b"mid:-2;x:-200;y:-200;z:-200;mpry:0,0,0;pitch:-3;roll:2;yaw:-179;")
    assert wire.endswith(b"baro:101.25;time:42;agx:-12.50;agy:3.00;agz:-998.00;\r\n")
    assert parse_state(wire) == report


def test_tello_sdk_state_parsed_by_djitellopy() -> None:
    from djitellopy import Tello  # parse_state is a static method: no socket is opened

    parsed = Tello.parse_state(StateReport(yaw=45, bat=12, h=80, baro=100.5).encode().decode())
    assert parsed["yaw"] == 45 and parsed["bat"] == 12 and parsed["h"] == 80
    assert parsed["baro"] == pytest.approx(100.5) and parsed["agz"] == pytest.approx(-1000.0)
    assert set(Tello.INT_STATE_FIELDS) | set(Tello.FLOAT_STATE_FIELDS) <= set(parsed)


@pytest.mark.parametrize(
    ("wire", "culprit"),
    [
        (b"mid:-2;pitch:0", "field 'roll' missing"),
        (StateReport().encode().replace(b"bat:100", b"bat:full"), "'bat' malformed"),
    ],
)
def test_tello_sdk_state_errors(wire: bytes, culprit: str) -> None:
    with pytest.raises(InputError, match=culprit):
        parse_state(wire)

"""The operator's console (fleet.hub.console): the live view through a pseudo-terminal in a shortened dry run with an
injected fault and a Ctrl-C typed at the terminal, and plain lines in a pipe (the session's short flight,
tests/fleet/conftest.py); the rows, the mission line and Ctrl-C's banner from a scripted manager snapshot."""

from __future__ import annotations

import fcntl
import io
import json
import logging
import math
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
import time
from types import SimpleNamespace

import pytest

from fleet.commands.dryrun.world import mission_of
from fleet.hub import failsafe
from fleet.hub.config import FailsafeConfig
from fleet.hub.console import _Watch, mission_line, watch
from fleet.hub.manager import Snapshot
from fleet.offline.replay import load_flight
from fleet.wire.modes import Mode

ANSI = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]|\x1b[()][0-9A-B]|\r")
DRONES = [f"tello{k}" for k in range(1, 5)]
# tello2's planner is killed 3 s into the mission (one 10 s letter): it hovers, then lands; the rest go on
DRYRUN = [
    sys.executable,
    "-m",
    "fleet.cli",
    "dryrun",
    "--drones",
    "4",
    "--mission",
    "S",
    "--hold",
    "10",
    "--kill-planner",
    "tello2=3",
]
ROW = re.compile(
    r"(tello\d)\s+(PLANNER|HOVER|LANDING|LANDED|TAKING_OFF)\s+(\d+) %\s+(\d+\.\d) s\s+(tracked|LOST)"
    r"\s+(alive|DEAD)\s+(\d+\.\d ms|—)\s+(-?\d+\.\d\d)\s+(-?\d+\.\d\d)\s+(-?\d+\.\d\d)"
)


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}


def _run_in_pty(
    cmd: list[str], timeout_s: float, press: tuple[str, bytes] | None = None, cols: int = 150, rows: int = 50
) -> tuple[int, str]:
    """Run cmd with stdin/stdout/stderr on a pseudo-terminal of cols × rows; its exit code and all it wrote.
    press = (text, keys): type keys at the terminal once text has appeared on it (b"\x03" is Ctrl-C: the
    terminal sends SIGINT to its foreground process group, as it does to an operator's)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
    env = {k: v for k, v in _env().items() if k not in ("COLUMNS", "LINES")}  # the terminal's size decides
    # a session of its own with the terminal as its controlling terminal, as a login shell sets it up: typed
    # Ctrl-C then signals its foreground process group
    ctty = "import fcntl, os, sys, termios; fcntl.ioctl(0, termios.TIOCSCTTY, 0); os.execv(sys.argv[1], sys.argv[1:])"
    proc = subprocess.Popen(
        [sys.executable, "-c", ctty, *cmd],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        env=env,
        close_fds=True,
        start_new_session=True,
    )
    os.close(slave)
    chunks, deadline = [], time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.5)
            if ready:
                try:
                    data = os.read(master, 1 << 16)
                except OSError:  # EIO: every writer closed the terminal
                    break
                if not data:
                    break
                chunks.append(data)
                if press is not None and press[0] in ANSI.sub("", b"".join(chunks).decode("utf-8", "replace")):
                    os.write(master, press[1])
                    press = None
            elif proc.poll() is not None:
                break
        code = proc.wait(10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
    return code, b"".join(chunks).decode("utf-8", "replace")


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_console_live_in_a_terminal_shows_every_drone_the_failsafe_and_ctrl_c(tmp_path):
    # Ctrl-C is typed once tello2 (its planner killed 3 s into the 10 s letter) hovered and went to land
    code, raw = _run_in_pty([*DRYRUN, "--out", str(tmp_path)], 160, press=("HOVER → LANDING", b"\x03"))
    text = ANSI.sub("", raw)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert code == s["exit_code"] == 130 and s["outcome"] == "interrupted", text[-3000:]  # landed, not finished
    by = {a["drone"]: a["by"] for a in s["aborts"]}
    assert by.pop("tello2") == "failsafe" and set(by.values()) == {"operator"}, s["aborts"]
    assert "\x1b[" in raw  # drawn with cursor movement and colour, not printed line by line
    rows = {m.group(1): m for m in ROW.finditer(text)}
    assert sorted(rows) == DRONES, text[-3000:]
    for m in rows.values():
        assert 0 <= int(m.group(3)) <= 100  # battery [%]
        assert float(m.group(4)) < 1.5  # link age [s]: the drones answer at 10 Hz
        assert -1.0 <= float(m.group(8)) <= 4.0 and -1.0 <= float(m.group(9)) <= 3.0  # x, y in the arena
    assert any(m.group(7).endswith("ms") for m in ROW.finditer(text))  # a planner's plan time
    flying = [m for m in ROW.finditer(text) if m.group(2) == "PLANNER"]
    assert flying and all(0.5 < float(m.group(10)) < 1.5 for m in flying)  # at the flight height
    assert re.search(r"tello2\s+HOVER\s+\d+ %\s+\d\.\d s\s+tracked\s+DEAD\s", text)  # its row, the planner dead
    assert "failsafe events, newest first" in text
    assert re.search(r"WARNING\s+tello2: PLANNER → HOVER: planner dead", text)
    # newest on top: in the last frame drawn, the landing event sits above the hover event
    last = text[text.rfind("failsafe events, newest first") :]
    assert last.index("HOVER → LANDING") < last.index("PLANNER → HOVER: planner dead")
    assert re.search(r"step 2 of 3: form S, \d+ s left · mission \d+ of 10 s · elapsed \d+ s of ≈ \d+ s", text)
    # Ctrl-C at the terminal reached the manager only: it says so on screen and lands the others itself
    assert "Ctrl-C: landing every drone — Ctrl-C again cuts the motors" in text
    assert any("interrupt: landing every drone" in e for e in s["failsafe_events"])
    assert {n: m[-3:] for n, m in s["modes"].items() if n != "tello2"} == dict.fromkeys(
        ["tello1", "tello3", "tello4"], ["PLANNER", "LANDING", "LANDED"]
    ), s["modes"]
    assert s["rrd_verified"] and s["collisions"] == 0, s["rrd_verify_output"]
    assert s["duration_s"] < 25.0  # before the letter's end
    heights = load_flight(tmp_path / s["rrd"]).p[-1, :, 2]
    assert float(heights.max()) < 0.05  # every drone on the floor
    assert "dryrun: 4 drones" in text and re.search(r"d_min \d\.\d{3} m, entering S \d\.\d\d,", text)


@pytest.mark.slow
def test_console_plain_lines_in_a_pipe(short_flight):
    out = short_flight.stdout  # the session's short flight, run in a pipe (tests/fleet/conftest.py)
    assert short_flight.code == 0, out[-3000:]
    assert "\x1b[" not in out  # no terminal codes in a pipe
    lines = out.splitlines()
    stamp = r"^\s*\d+\.\d s  "
    assert all(re.match(stamp, ln) for ln in lines[:-2]), out
    assert lines[-1] == "dryrun: completed, exit 0", out
    assert re.search(
        stamp + r"step 2 of 3: form S, 10 s left · mission 0 of 10 s · elapsed \d+ s of ≈ \d+ s", out, re.M
    )
    assert re.search(stamp + r"modes: TAKING_OFF ×3$", out, re.M)
    # the stages in order (a pre-flight shorter than the console's sampling period is not printed)
    stages = [re.search(stamp + re.escape(s), out, re.M) for s in ("connecting", "starting planners (")]
    stages += [re.search(stamp + s + "$", out, re.M) for s in ("flying", "down")]
    assert all(stages) and sorted(m.start() for m in stages) == [m.start() for m in stages], out
    assert re.search(stamp + r"modes: PLANNER ×3$", out, re.M)
    assert re.search(stamp + r"modes: LANDED ×3$", out, re.M)
    assert re.match(
        r"dryrun: 3 drones, \d+ s, collisions 0, d_min \d\.\d{3} m, entering S \d\.\d\d, rrd verified True", lines[-2]
    )


# --- a scripted manager: rendering without a flight -------------------------------------------------------------


class _FakeManager:
    """The read-only interface the console uses (Manager.snapshot, Manager.events_since) over scripted values."""

    def __init__(self) -> None:
        self.cfg = SimpleNamespace(mission=mission_of("SY", 3, hold_s=10.0), failsafe=FailsafeConfig())
        self.snap = Snapshot(
            "flying", dict.fromkeys(["tello1", "tello2", "tello3"], Mode.PLANNER), None, {}, -1.0, 0, 0, 0
        )
        self.events: list[tuple[float, failsafe.Event]] = []

    def snapshot(self) -> Snapshot:
        return self.snap

    def events_since(self, count: int) -> tuple[int, list[tuple[float, failsafe.Event]]]:
        return len(self.events), self.events[count:]

    def fire(self, drone: str | None, text: str) -> None:
        self.events.append((time.monotonic(), failsafe.Event(logging.WARNING, drone, text)))
        self.snap = Snapshot(**{**self.snap.__dict__, "events": len(self.events)})


def _health(battery: float, tracked: bool = True, alive: bool = True) -> failsafe.DroneHealth:
    return failsafe.DroneHealth(
        position=(1.23456, 0.5, 1.0), tracked=tracked, planner_alive=alive, link_age_s=0.04, battery_pct=battery
    )


def _draw(w: _Watch) -> str:
    buf = io.StringIO()
    from rich.console import Console

    Console(file=buf, width=150, color_system=None).print(w.render())
    return buf.getvalue()


def test_console_rows_mission_line_and_ctrl_c_banner():
    m = _FakeManager()
    w = _Watch(m, io.StringIO(), expected_s=40.0)
    first = _draw(w)
    assert "step 1 of 4: takeoff" in first and "elapsed 0 s of ≈ 40 s" in first
    assert all(re.search(rf"{n}\s+PLANNER\s+—", first) for n in ("tello1", "tello2", "tello3"))  # no health yet
    health = failsafe.FleetHealth(
        {"tello1": _health(87.0), "tello2": _health(12.0, tracked=False), "tello3": _health(math.nan, alive=False)}
    )
    m.snap = Snapshot(
        "flying",
        {"tello1": Mode.PLANNER, "tello2": Mode.HOVER, "tello3": Mode.PLANNER},
        health,
        {"tello1": 3456.0},
        12.4,
        2,
        0,
        0,
    )
    m.fire("tello2", "PLANNER → HOVER: body untracked")
    m.fire("tello2", "HOVER → LANDING: hovered 2.0 s (body): land")
    text = _draw(w)
    assert re.search(r"tello1\s+PLANNER\s+87 %\s+0\.0 s\s+tracked\s+alive\s+3\.5 ms\s+1\.23\s+0\.50\s+1\.00", text)
    assert re.search(r"tello2\s+HOVER\s+12 %\s+0\.0 s\s+LOST\s+alive\s+—", text)
    assert re.search(r"tello3\s+PLANNER\s+\?\s+0\.0 s\s+tracked\s+DEAD", text)
    assert "step 3 of 4: form Y, 8 s left · mission 12 of 20 s" in text
    assert text.index("HOVER → LANDING") < text.index("PLANNER → HOVER")  # newest on top
    assert "Ctrl-C" not in text
    m.snap = Snapshot(**{**m.snap.__dict__, "signals": 1})
    assert "Ctrl-C: landing every drone — Ctrl-C again cuts the motors" in _draw(w)
    m.snap = Snapshot(**{**m.snap.__dict__, "signals": 2})
    assert "second Ctrl-C: EMERGENCY, motors cut" in _draw(w)


def test_console_plain_lines_from_a_scripted_flight():
    m, out = _FakeManager(), io.StringIO()
    with watch(m, out, live=False):
        time.sleep(0.4)
        m.snap = Snapshot(**{**m.snap.__dict__, "t_mission": 0.1, "step": 1})
        m.fire("tello3", "PLANNER → HOVER: planner dead")
        time.sleep(0.4)
        m.snap = Snapshot(**{**m.snap.__dict__, "signals": 1})
    lines = out.getvalue().splitlines()
    text = "\n".join(lines)
    assert re.search(r"^\s+\d\.\d s  flying$", text, re.M)
    assert re.search(r"^\s+\d\.\d s  modes: PLANNER ×3$", text, re.M)
    assert re.search(r"step 2 of 4: form S, 10 s left · mission 0 of 20 s", text)
    assert re.search(r"WARNING\s+tello3: PLANNER → HOVER: planner dead$", text, re.M)
    assert text.count("Ctrl-C: landing every drone") == 1  # printed once, after the body ended too
    assert text.count("planner dead") == 1


def test_mission_line_after_the_mission_end():
    plan = mission_of("S", 2, hold_s=5.0)
    snap = Snapshot("flying", {}, None, {}, 7.0, 2, 0, 0)
    assert mission_line(plan, snap) == "step 3 of 3: land · mission 5 of 5 s"


def test_dryrun_summary_line_is_rounded_for_people():
    from fleet.commands.dryrun import summary_line

    summary = {
        "drones": 10,
        "duration_s": 131.4,
        "collisions": 0,
        "d_min": 0.30612345678,
        "rrd_verified": True,
        "shapes": [
            {"label": c, "entering_rate_max": v} for c, v in zip("SYSU", (1.0, 0.999999, 0.9, 1.0), strict=True)
        ],
    }
    assert summary_line(summary, "runs/dryrun") == (
        "dryrun: 10 drones, 131 s, collisions 0, d_min 0.306 m, entering S 1.00 Y 1.00 S 0.90 U 1.00, "
        "rrd verified True → runs/dryrun/summary.json"
    )
    assert "d_min —, entering —," in summary_line({"drones": 2}, "x")  # a run that never flew


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["--kill-planner", "tello2"],
            "argument --kill-planner: expected NAME=SECONDS (mission time ≥ 0), got 'tello2'",
        ),
        (["--stop-planner", "tello2=-1"], "argument --stop-planner: expected NAME=SECONDS"),
        (["--drones", "2", "--kill-planner", "tello3=1"], "--kill-planner/--stop-planner: no drone 'tello3'"),
    ],
)
def test_dryrun_planner_faults_are_checked_before_anything_starts(args, message, capsys, tmp_path):
    from fleet.cli import main

    try:
        code = main(["dryrun", "--out", str(tmp_path / "out"), *args])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_console_keeps_the_newest_events_in_sight_at_any_fleet_size():
    """30 drones on a 40-line terminal: the whole view fits in 40 lines, the events panel shows all of its newest
    events, the drones that need a look are rows, the rest are counted."""
    from rich.console import Console

    names = [f"tello{k}" for k in range(1, 31)]
    m = _FakeManager()
    modes = dict.fromkeys(names, Mode.PLANNER) | {"tello17": Mode.HOVER, "tello29": Mode.LANDING}
    health = {n: _health(80.0, tracked=n != "tello23") for n in names}
    m.snap = Snapshot("flying", modes, failsafe.FleetHealth(health), {}, 12.0, 2, 0, 0)
    w = _Watch(m, io.StringIO(), expected_s=40.0)
    for k in range(12):
        m.fire(f"tello{k + 1}", f"event number {k}")
    buf = io.StringIO()
    console = Console(file=buf, width=150, height=40, color_system=None)
    console.print(w.render(console))
    text = buf.getvalue()
    assert len(text.splitlines()) <= 40, text
    shown = [k for k in range(12) if re.search(rf"event number {k}\b", text)]
    assert shown == list(range(4, 12)), text  # the newest EVENTS_SHOWN = 8
    rows = re.findall(r"^\s*(tello\d+)\s+(PLANNER|HOVER|LANDING)", text, re.M)
    assert [r[0] for r in rows[:3]] == ["tello17", "tello23", "tello29"], rows  # the ones to look at first
    counted = re.search(r"… (\d+) more: PLANNER ×(\d+)", text)
    assert counted and int(counted.group(1)) == 30 - len(rows) == int(counted.group(2)), text
    assert len(rows) >= 20
    # a tall terminal shows every drone and no count
    buf = io.StringIO()
    tall = Console(file=buf, width=150, height=60, color_system=None)
    tall.print(w.render(tall))
    assert len(re.findall(r"^\s*tello\d+\s", buf.getvalue(), re.M)) == 30 and "more:" not in buf.getvalue()

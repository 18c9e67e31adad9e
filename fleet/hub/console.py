"""The operator's console of `fly` and `dryrun`: the fleet at a glance while the manager flies.

`watch(manager)` is a context manager around `Manager.run()`. On a terminal it draws a live rich view —
the mission step, shape and time left, elapsed against expected, what Ctrl-C does now, the failsafe events
newest on top, and one row per drone (mode, battery, link age, tracked, planner alive and plan time,
position). The events always fit: when the terminal is too short for every drone, the drones that need a look
(not under planner control, untracked, planner dead, battery low) come first and one line counts the rest.
Elsewhere (a pipe, CI) it prints plain lines instead: the stage, each mission step, the census of modes when it
changes, every failsafe event. It only reads `Manager.snapshot()` and `Manager.events_since()`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from typing import IO, Any

from rich import box
from rich.console import Console, Group
from rich.live import Live
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from fleet.hub.mission import Form, MissionPlan, step_kind

REFRESH_HZ = 4.0
EVENTS_SHOWN = 8  # rows of the events panel
TABLE_FRAME = 4  # lines of the drone table besides its rows: the header, its rule, a blank, the caption
LANDING_S = 6.0  # expected: from the landing step's start until every drone is down


def step_label(plan: MissionPlan, index: int) -> str:
    """'form S', 'takeoff', 'hold', … of step `index`."""
    step = plan.steps[index]
    if isinstance(step, Form):
        return f"form {step.shape.text}" if step.shape.text is not None else f"form {step.shape.image.name}"  # type: ignore[union-attr]
    return step_kind(step)


def mission_line(plan: MissionPlan, snap: Any) -> str:
    """'step 2 of 4: form S, 12 s left · mission 14 of 39 s' (before take-off: 'step 1 of 4: takeoff')."""
    n, k = len(plan.steps), snap.step
    head = f"step {k + 1} of {n}: {step_label(plan, k)}"
    t = snap.t_mission
    if t < 0:
        return head
    end = float(plan.ends[k])
    left = f", {end - t:.0f} s left" if math.isfinite(end) else ""
    return f"{head}{left} · mission {min(t, plan.duration):.0f} of {plan.duration:.0f} s"


def signal_line(signals: int) -> str | None:
    """What Ctrl-C has done so far, None before the first."""
    if signals == 1:
        return "Ctrl-C: landing every drone — Ctrl-C again cuts the motors"
    if signals >= 2:
        return "second Ctrl-C: EMERGENCY, motors cut"
    return None


def event_line(t0: float, at: float, event: Any) -> str:
    """'  12.3 s  tello1: PLANNER → HOVER: body untracked' (seconds since the console started)."""
    who = f"{event.drone}: " if event.drone else ""
    return f"{at - t0:7.1f} s  {logging.getLevelName(event.level):<8} {who}{event.text}"


def _age(seconds: float) -> str:
    return "never" if not math.isfinite(seconds) else f"{seconds:.1f} s"


class _Watch:
    """Polls the manager; renders (terminal) or prints lines (plain)."""

    def __init__(self, manager: Any, out: IO[str], expected_s: float | None) -> None:
        self.m, self.out, self.plan = manager, out, manager.cfg.mission
        self.fs = manager.cfg.failsafe
        self.t0 = time.monotonic()
        self.expected_s = expected_s
        self.seen = 0
        self.recent: list[str] = []  # newest first
        self.takeoff_done_at: float | None = None

    # --- shared ------------------------------------------------------------------------------------------------
    def poll(self) -> tuple[Any, list[str]]:
        snap = self.m.snapshot()
        self.seen, events = self.m.events_since(self.seen)
        new = [event_line(self.t0, at, ev) for at, ev in events]
        self.recent = (new[::-1] + self.recent)[:EVENTS_SHOWN]
        if snap.t_mission >= 0 and self.takeoff_done_at is None:
            self.takeoff_done_at = time.monotonic() - snap.t_mission
        return snap, new

    def progress(self) -> str:
        """'elapsed 45 s of ≈ 130 s' (the estimate is refined once the take-off is done)."""
        elapsed = time.monotonic() - self.t0
        if self.takeoff_done_at is not None:
            expected = self.takeoff_done_at - self.t0 + self.plan.duration + LANDING_S
        elif self.expected_s is not None:
            expected = self.expected_s
        else:
            return f"elapsed {elapsed:.0f} s"
        return f"elapsed {elapsed:.0f} s of ≈ {expected:.0f} s"

    # --- terminal ----------------------------------------------------------------------------------------------
    def render(self, console: Console | None = None) -> Group:
        """The live view; on `console` (None: unlimited height) the drone table gets the lines the head, the
        banner and the events panel leave."""
        snap, _ = self.poll()
        head = Text(f"tello-fleet · {snap.stage} · ", style="bold")
        head.append(mission_line(self.plan, snap))
        head.append(f" · {self.progress()}")
        parts: list[Any] = [head]
        warn = signal_line(snap.signals)
        if warn:
            parts.append(Text(warn, style="bold white on red"))
        events = Text("\n".join(self.recent) if self.recent else "(none)")
        parts.append(Panel(events, title="failsafe events, newest first", title_align="left"))
        rows = None
        if console is not None:
            used = sum(len(console.render_lines(part, console.options, pad=False)) for part in parts)
            rows = max(1, console.size.height - used - TABLE_FRAME)
        parts.append(self.table(snap, rows))
        return Group(*parts)

    def table(self, snap: Any, rows: int | None = None) -> Table:
        """One row per drone; with `rows` fewer than the drones, rows − 1 of them, those that need a look first,
        and a caption that counts the rest by mode."""
        t = Table(box=box.SIMPLE_HEAD, expand=False, pad_edge=False)
        for col in ("drone", "mode", "battery", "link", "mocap", "planner", "plan", "position [m]"):
            t.add_column(col, justify="right" if col in ("battery", "link", "plan") else "left", no_wrap=True)
        health = snap.health.drones if snap.health is not None else {}
        names = list(snap.modes)
        if rows is not None and rows < len(names):
            names.sort(key=lambda n: not self._needs_look(snap.modes[n], health.get(n)))  # stable: keeps the order
            names, rest = names[: max(0, rows - 1)], names[max(0, rows - 1) :]
            census = Counter(snap.modes[n].name for n in rest)
            t.caption = f"… {len(rest)} more: " + ", ".join(f"{m} ×{k}" for m, k in sorted(census.items()))
            t.caption_justify = "left"
        self._rows(t, snap, health, names)
        return t

    def _needs_look(self, mode: Any, h: Any) -> bool:
        """Not under planner control (in flight), untracked, planner dead or battery near critical."""
        flying = self.takeoff_done_at is not None
        if (flying and mode.name != "PLANNER") or mode.name in ("HOVER", "LOST", "EMERGENCY"):
            return True
        return h is not None and (not h.tracked or not h.planner_alive or h.battery_pct <= self.fs.battery_critical + 5)

    def _rows(self, t: Table, snap: Any, health: Any, names: list[str]) -> None:
        for name in names:
            mode = snap.modes[name]
            h = health.get(name)
            if h is None:
                t.add_row(name, mode.name, "—", "—", "—", "—", "—", "—")
                continue
            bat = h.battery_pct
            bat_style = (
                (
                    "red"
                    if bat <= self.fs.battery_critical + 5
                    else "yellow"
                    if bat < self.fs.battery_takeoff_min
                    else ""
                )
                if math.isfinite(bat)
                else "dim"
            )
            link_style = "red" if h.link_age_s > self.fs.link_timeout_s else ""
            plan = snap.plan_us.get(name)
            pos = h.position
            t.add_row(
                name,
                Text(mode.name, style="bold red" if mode.name in ("HOVER", "LOST", "EMERGENCY") else ""),
                Text("?" if not math.isfinite(bat) else f"{bat:.0f} %", style=bat_style),
                Text(_age(h.link_age_s), style=link_style),
                Text("tracked" if h.tracked else "LOST", style="" if h.tracked else "bold red"),
                Text("alive" if h.planner_alive else "DEAD", style="" if h.planner_alive else "bold red"),
                "—" if plan is None else f"{plan / 1000:.1f} ms",
                "—" if not all(map(math.isfinite, pos)) else f"{pos[0]:5.2f} {pos[1]:5.2f} {pos[2]:5.2f}",
            )

    # --- plain lines -------------------------------------------------------------------------------------------
    def lines(self, stop: threading.Event) -> None:
        """Print a line for each stage, step, census of modes and event until `stop`, and once more after it."""
        last: tuple[str, int, str, int] = ("", -1, "", 0)
        while True:
            done = stop.wait(1.0 / REFRESH_HZ)
            snap, new = self.poll()
            census = ", ".join(
                f"{mode} ×{k}" for mode, k in sorted(Counter(m.name for m in snap.modes.values()).items())
            )
            now = time.monotonic() - self.t0
            out = []
            if snap.stage != last[0]:
                out.append(f"{now:7.1f} s  {snap.stage}")
            if snap.stage == "flying" and snap.step != last[1]:
                out.append(f"{now:7.1f} s  {mission_line(self.plan, snap)} · {self.progress()}")
            if snap.signals != last[3] and signal_line(snap.signals):
                out.append(f"{now:7.1f} s  {signal_line(snap.signals)}")
            out += new
            if census != last[2]:
                out.append(f"{now:7.1f} s  modes: {census}")
            if out:
                print("\n".join(out), file=self.out, flush=True)
            last = (snap.stage, snap.step, census, snap.signals)
            if done:
                return


@contextlib.contextmanager
def watch(
    manager: Any, out: IO[str] | None = None, *, expected_s: float | None = None, live: bool | None = None
) -> Iterator[None]:
    """Show `manager` while the body runs (Manager.run()): live on a terminal, plain lines otherwise.
    out: default sys.stdout; expected_s: the run's expected length before take-off; live: force a mode."""
    out = sys.stdout if out is None else out
    w = _Watch(manager, out, expected_s)
    if live is None:
        live = out.isatty()
    if not live:
        stop = threading.Event()
        thread = threading.Thread(target=w.lines, args=(stop,), name="console", daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join(2.0)
        return
    console = Console(file=out)
    with Live(
        console=console,
        get_renderable=lambda: w.render(console),
        refresh_per_second=REFRESH_HZ,
        redirect_stdout=True,
        redirect_stderr=True,
    ):
        # log handlers hold the real stderr: send their lines through the live display (printed above it)
        handlers = [
            h
            for h in logging.getLogger().handlers
            if isinstance(h, logging.StreamHandler) and getattr(h, "stream", None) in (sys.__stderr__, sys.__stdout__)
        ]
        old = [h.setStream(sys.stderr) for h in handlers]
        try:
            yield
        finally:
            for h, stream in zip(handlers, old, strict=True):
                h.setStream(stream)

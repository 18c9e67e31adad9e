"""Failsafe rules and pre-flight checks, pure: health and modes in, mode changes, actions and events out.

Time is passed in (`now`, seconds on any monotonic clock; ages are seconds before `now`). The manager calls
`decide` every tick and keeps the FailsafeState it returns for the next call. An action is emitted once, when
a drone enters the mode that needs it; the manager keeps its effect (sticks at zero while HOVER).

Rules, for each drone, the first that applies wins:
1. Signals: the first Ctrl-C / SIGTERM lands every airborne drone; a second one cuts the motors (EMERGENCY)
   of every airborne drone, lost ones included.
2. Link: a drone silent for more than link_timeout_s is LOST; when it answers again it lands if it was in
   the air, else it is CONNECTED again.
3. In the air (TAKING_OFF, PLANNER, HOVER; LANDING drones only follow 1 and 2):
   a. tracked outside the geofence → stop (HOVER action) and land;
   b. battery at or below battery_critical → land;
   c. mocap stream stale (no frame for more than mocap_stale_s) → hover; land once it has been stale for
      mocap_land_after_s; if it comes back first, the drones it stopped resume PLANNER;
   c'. its identity in doubt (the body feeding it was renumbered, renamed or jumped: fleet.hub.watchdog
      IdentityWatch) → hover; once confirmed again within hover_then_land_s it resumes PLANNER, else it lands;
   d. its body lost (untracked for more than pose_stale_s) → hover, land hover_then_land_s later;
   e. under planner control and its planner dead (no liveliness) or hung (no command for more than
      planner_timeout_s) → hover, land hover_then_land_s later.
   A hover of d or e (or any HOVER this module did not start) always ends in a landing.
Untracked drones that may still fly are listed in `avoid_last_pose`: the others keep avoiding their last pose.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

from fleet.hub.config import FailsafeConfig, Geofence
from fleet.wire.modes import Mode, transition


class Action(enum.Enum):
    """A command for one drone: HOVER = sticks to zero (rc 0 0 0 0), LAND = 'land', EMERGENCY = 'emergency'."""

    HOVER = "hover"
    LAND = "land"
    EMERGENCY = "emergency"


@dataclass(frozen=True)
class Event:
    """A line for the log: `level` (a logging level), the drone it is about (None for the fleet), `text`."""

    level: int
    drone: str | None
    text: str


@dataclass(frozen=True)
class DroneHealth:
    """What the manager knows about one drone at `now`. Ages [s] before now (inf: never).

    position      : (x, y, z) last known position [m, world], held while untracked
    tracked       : the mocap tracked its body in the latest frame
    pose_age_s    : since its body was last tracked
    planner_alive : its planner process holds its liveliness token
    planner_age_s : since its planner last sent a command
    link_age_s    : since the drone last answered or sent a state packet
    battery_pct   : last reported battery [%] (NaN: unknown)
    identity_doubt: why the mocap's body for it may not be it ('' when it is trusted)
    """

    position: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    tracked: bool = True
    pose_age_s: float = 0.0
    planner_alive: bool = True
    planner_age_s: float = 0.0
    link_age_s: float = 0.0
    battery_pct: float = math.nan
    identity_doubt: str = ""


@dataclass(frozen=True)
class FleetHealth:
    """The fleet at `now`: each drone's health, the age of the last mocap frame [s], signals received so far."""

    drones: Mapping[str, DroneHealth]
    mocap_age_s: float = 0.0
    signals: int = 0


@dataclass(frozen=True)
class Hover:
    """A failsafe hover of one drone: since [s], why ('mocap', 'identity', 'body', 'planner', 'held'), when it
    lands [s]."""

    since: float
    reason: str
    land_at: float


@dataclass(frozen=True)
class FailsafeState:
    """What `decide` remembers between calls: hovers it started, signals acted on, drones lost in the air."""

    hovers: Mapping[str, Hover] = field(default_factory=dict)
    signals: int = 0
    lost_airborne: frozenset[str] = frozenset()


@dataclass(frozen=True)
class Decision:
    """The outcome of one tick: every drone's mode, actions for some (in order), log events, the next state,
    and the drones whose last pose the others keep avoiding."""

    modes: dict[str, Mode]
    actions: dict[str, tuple[Action, ...]]
    events: tuple[Event, ...]
    state: FailsafeState
    avoid_last_pose: frozenset[str]


_ON_GROUND_LINKED = frozenset({Mode.CONNECTED, Mode.LANDED})
_Outcome = tuple[Mode, tuple[Action, ...], str | None, int, Hover | None]  # mode, actions, event, level, hover


def decide(
    now: float,
    modes: Mapping[str, Mode],
    health: FleetHealth,
    cfg: FailsafeConfig,
    state: FailsafeState = FailsafeState(),
    *,
    geofence: Geofence | None = None,
) -> Decision:
    """Apply the rules (module docstring) to every drone in `modes`; each needs an entry in health.drones."""
    missing = sorted(set(modes) - set(health.drones))
    if missing:
        raise ValueError(f"no health for drone(s) {', '.join(missing)}")
    events: list[Event] = []
    signal = health.signals if health.signals > state.signals else 0
    if signal == 1:
        events.append(Event(logging.WARNING, None, "interrupt: landing every drone (interrupt again for emergency)"))
    elif signal >= 2:
        events.append(Event(logging.CRITICAL, None, "second interrupt: emergency, motors off"))
    stale = health.mocap_age_s > cfg.mocap_stale_s
    new_modes: dict[str, Mode] = {}
    actions: dict[str, tuple[Action, ...]] = {}
    hovers: dict[str, Hover] = {}
    lost_airborne = set(state.lost_airborne)
    for name, mode in modes.items():
        h = health.drones[name]
        outcome = (
            _signal(mode, name in lost_airborne, signal)
            or _link(mode, h, cfg, name in lost_airborne)
            or (
                _airborne(now, mode, h, stale, health.mocap_age_s, cfg, state.hovers.get(name), geofence)
                if mode in (Mode.TAKING_OFF, Mode.PLANNER, Mode.HOVER)
                else None
            )
            or (mode, (), None, 0, None)
        )
        new, acts, text, level, hover = outcome
        new_modes[name] = transition(mode, new, name)
        if acts:
            actions[name] = acts
        if text:
            events.append(Event(level, name, f"{mode.name} → {new.name}: {text}" if new != mode else text))
        if hover is not None:
            hovers[name] = hover
        if new == Mode.LOST and mode.airborne:
            lost_airborne.add(name)
        elif new != Mode.LOST:
            lost_airborne.discard(name)
    avoid = frozenset(
        n
        for n, m in new_modes.items()
        if (m.airborne or (m == Mode.LOST and n in lost_airborne)) and _body_lost(health.drones[n], cfg)
    )
    next_state = replace(
        state, hovers=hovers, signals=max(state.signals, health.signals), lost_airborne=frozenset(lost_airborne)
    )
    return Decision(new_modes, actions, tuple(events), next_state, avoid)


def _body_lost(h: DroneHealth, cfg: FailsafeConfig) -> bool:
    return not h.tracked and h.pose_age_s > cfg.pose_stale_s


def _signal(mode: Mode, lost_in_air: bool, signal: int) -> _Outcome | None:
    """Rule 1: a new first signal lands the airborne drones, a second one cuts them."""
    if signal >= 2 and (mode.airborne or (mode == Mode.LOST and lost_in_air)):
        return Mode.EMERGENCY, (Action.EMERGENCY,), "emergency", logging.CRITICAL, None
    if signal == 1 and mode.airborne and mode != Mode.LANDING:
        return Mode.LANDING, (Action.LAND,), "land (interrupt)", logging.WARNING, None
    return None


def _link(mode: Mode, h: DroneHealth, cfg: FailsafeConfig, lost_in_air: bool) -> _Outcome | None:
    """Rule 2: silent → LOST; answering again → land it (if it was in the air) or CONNECTED."""
    silent = h.link_age_s > cfg.link_timeout_s
    if silent and (mode.airborne or mode in _ON_GROUND_LINKED):
        return Mode.LOST, (), f"silent for {h.link_age_s:.1f} s (> {cfg.link_timeout_s} s): lost", logging.ERROR, None
    if not silent and mode == Mode.LOST:
        if lost_in_air:
            return Mode.LANDING, (Action.LAND,), "answers again: land", logging.WARNING, None
        return Mode.CONNECTED, (), "answers again", logging.INFO, None
    return None


def _airborne(
    now: float,
    mode: Mode,
    h: DroneHealth,
    stale: bool,
    mocap_age: float,
    cfg: FailsafeConfig,
    hover: Hover | None,
    fence: Geofence | None,
) -> _Outcome | None:
    """Rule 3 for a drone taking off, under planner control or hovering."""
    land = (Mode.LANDING, (Action.LAND,))
    if fence is not None and h.tracked and not bool(fence.contains(h.position)[0]):
        where = ", ".join(f"{c:.2f}" for c in h.position)
        return (
            Mode.LANDING,
            (Action.HOVER, Action.LAND),
            f"outside the geofence at ({where}): stop and land",
            logging.ERROR,
            None,
        )
    if h.battery_pct <= cfg.battery_critical:
        return *land, f"battery {h.battery_pct:.0f} % ≤ {cfg.battery_critical:g} %: land", logging.ERROR, None
    if stale:
        if mocap_age >= cfg.mocap_land_after_s:
            return *land, f"mocap stale for {mocap_age:.2f} s (≥ {cfg.mocap_land_after_s} s): land", logging.ERROR, None
        if mode != Mode.HOVER:
            return (
                Mode.HOVER,
                (Action.HOVER,),
                f"mocap stale for {mocap_age:.2f} s: hover",
                logging.WARNING,
                Hover(now, "mocap", math.inf),
            )
    identity = _identity(now, mode, h, cfg, hover)
    if identity is not None:
        return identity
    problem = _problem(mode if mode != Mode.HOVER else Mode.PLANNER, h, cfg)
    later = f"land in {cfg.hover_then_land_s:g} s"
    if mode != Mode.HOVER:
        if problem is None:
            return None
        reason, text = problem
        return (
            Mode.HOVER,
            (Action.HOVER,),
            f"{text}: hover, {later}",
            logging.WARNING,
            Hover(now, reason, now + cfg.hover_then_land_s),
        )
    if hover is not None and hover.reason in ("mocap", "identity") and not stale:
        if problem is None:
            back = "mocap back" if hover.reason == "mocap" else "identity confirmed"
            return Mode.PLANNER, (), f"{back}: resume", logging.INFO, None
        reason, text = problem
        return (
            Mode.HOVER,
            (),
            f"{'mocap back' if hover.reason == 'mocap' else 'identity confirmed'} but {text}: {later}",
            logging.WARNING,
            Hover(now, reason, now + cfg.hover_then_land_s),
        )
    if hover is None:  # a HOVER this module did not start: it ends in a landing too
        hover = Hover(now, "held", now + cfg.hover_then_land_s)
    if now >= hover.land_at:
        return *land, f"hovered {now - hover.since:.1f} s ({hover.reason}): land", logging.WARNING, None
    return Mode.HOVER, (), None, 0, hover


def _identity(now: float, mode: Mode, h: DroneHealth, cfg: FailsafeConfig, hover: Hover | None) -> _Outcome | None:
    """Rule 3c': a drone whose identity is in doubt hovers until it is confirmed, for hover_then_land_s at most."""
    if not h.identity_doubt:
        return None
    if mode != Mode.HOVER or hover is None or hover.reason != "identity":
        text = f"identity in doubt ({h.identity_doubt}): hover until confirmed, land in {cfg.hover_then_land_s:g} s"
        acts = (Action.HOVER,) if mode != Mode.HOVER else ()
        return Mode.HOVER, acts, text, logging.WARNING, Hover(now, "identity", now + cfg.hover_then_land_s)
    if now >= hover.land_at:
        return (
            Mode.LANDING,
            (Action.LAND,),
            f"identity not confirmed in {now - hover.since:.1f} s: land",
            logging.ERROR,
            None,
        )
    return Mode.HOVER, (), None, 0, hover


def _problem(mode: Mode, h: DroneHealth, cfg: FailsafeConfig) -> tuple[str, str] | None:
    """(reason, text) if rule 3d ('body') or 3e ('planner') applies to a drone in `mode`, else None."""
    if _body_lost(h, cfg):
        return "body", f"body untracked for {h.pose_age_s:.2f} s"
    if mode == Mode.PLANNER and not h.planner_alive:
        return "planner", "planner dead"
    if mode == Mode.PLANNER and h.planner_age_s > cfg.planner_timeout_s:
        return "planner", f"planner silent for {h.planner_age_s:.2f} s"
    return None


# ------------------------------------------------------------------------------------------ pre-flight


@dataclass(frozen=True)
class CheckResult:
    """One pre-flight check: what, passed or not, the value measured and the limit it is held to."""

    check: str
    ok: bool
    value: str
    limit: str


def preflight(
    health: FleetHealth, mocap_rate_hz: float, cfg: FailsafeConfig, geofence: Geofence | None = None
) -> list[CheckResult]:
    """Mocap rate in its band, then for every drone: link up, body tracked, battery, planner alive, in the fence."""
    lo, hi = cfg.mocap_rate_band_hz
    rate = "no frames" if not math.isfinite(mocap_rate_hz) else f"{mocap_rate_hz:.1f} Hz"
    out = [CheckResult("mocap rate", bool(lo <= mocap_rate_hz <= hi), rate, f"{lo:g}..{hi:g} Hz")]
    for name, h in health.drones.items():
        out += [
            CheckResult(
                f"{name} link", h.link_age_s <= cfg.link_timeout_s, _age(h.link_age_s), f"≤ {cfg.link_timeout_s:g} s"
            ),
            CheckResult(
                f"{name} tracked",
                h.tracked and h.pose_age_s <= cfg.pose_stale_s,
                "tracked" if h.tracked else f"untracked, {_age(h.pose_age_s)}",
                f"≤ {cfg.pose_stale_s:g} s",
            ),
            CheckResult(
                f"{name} battery",
                h.battery_pct >= cfg.battery_takeoff_min,
                "unknown" if math.isnan(h.battery_pct) else f"{h.battery_pct:.0f} %",
                f"≥ {cfg.battery_takeoff_min:g} %",
            ),
            CheckResult(f"{name} planner", h.planner_alive, "alive" if h.planner_alive else "not running", "alive"),
        ]
        if geofence is not None:
            inside = h.tracked and bool(geofence.contains(h.position)[0])
            out.append(
                CheckResult(
                    f"{name} in geofence",
                    inside,
                    "(" + ", ".join(f"{c:.2f}" for c in h.position) + ")",
                    f"x {geofence.lo[0]:g}..{geofence.hi[0]:g}, y {geofence.lo[1]:g}..{geofence.hi[1]:g}",
                )
            )
    return out


def _age(seconds: float) -> str:
    return "never" if math.isinf(seconds) else f"{seconds:.2f} s ago"


def format_table(results: list[CheckResult]) -> str:
    """The pass/fail table, one check a line, then a verdict line 'pre-flight PASS …' or 'pre-flight FAIL …'."""
    rows = [("CHECK", "VALUE", "LIMIT", "RESULT")] + [
        (r.check, r.value, r.limit, "pass" if r.ok else "FAIL") for r in results
    ]
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip() for row in rows]
    failed = [r.check for r in results if not r.ok]
    verdict = (
        f"pre-flight PASS: {len(results)} checks"
        if not failed
        else f"pre-flight FAIL: {len(failed)} of {len(results)} checks failed ({', '.join(failed)})"
    )
    return "\n".join(lines + [verdict])

"""Failsafe rules over simulated time: one scenario per rule, asserting each drone's mode sequence and timing."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import pytest

from fleet.hub.config import FailsafeConfig, Geofence
from fleet.hub.failsafe import Action, DroneHealth, FailsafeState, FleetHealth, decide
from fleet.wire.modes import Mode

CFG = FailsafeConfig()  # pose/mocap stale 0.25 s, mocap land 3 s, planner 0.5 s, hover→land 2 s, link 1.5 s
DT = 0.1
NAMES = ("a", "b", "c")
FENCE = Geofence((-2.0, -2.0, -math.inf), (2.0, 2.0, 2.5))


def ok(i: int = 0) -> DroneHealth:
    return DroneHealth(position=(0.5 * i, 0.0, 1.0), battery_pct=80.0)


def fly(health_at: Callable[[float], FleetHealth], seconds: float, modes=None, fence=None):
    """Run decide every DT from t = 0; returns {drone: [(t, mode, actions), …]} of the changes, and every decision."""
    modes = dict(modes or {n: Mode.PLANNER for n in NAMES})
    state = FailsafeState()
    changes: dict[str, list] = {n: [] for n in modes}
    decisions = []
    for k in range(round(seconds / DT) + 1):
        t = round(k * DT, 6)
        d = decide(t, modes, health_at(t), CFG, state, geofence=fence)
        for n, m in d.modes.items():
            if m != modes[n] or n in d.actions:
                changes[n].append((t, m, d.actions.get(n, ())))
        decisions.append((t, d))
        modes, state = d.modes, d.state
    return changes, decisions


def fleet(t: float, mocap_age: float = 0.0, signals: int = 0, **drones: DroneHealth) -> FleetHealth:
    base = {n: ok(i) for i, n in enumerate(NAMES)}
    return FleetHealth({**base, **drones}, mocap_age_s=mocap_age, signals=signals)


def untracked(i: int, age: float) -> DroneHealth:
    return DroneHealth(position=ok(i).position, tracked=False, pose_age_s=age, battery_pct=80.0)


def test_healthy_fleet_keeps_flying_quietly():
    changes, decisions = fly(lambda t: fleet(t), 5.0)
    assert changes == {n: [] for n in NAMES}
    assert all(not d.events and not d.avoid_last_pose for _, d in decisions)


def test_mocap_stale_all_hover_then_land_after_the_timeout():
    def health(t):  # the stream stops at t = 1 s: every body ages with it
        age = max(0.0, t - 1.0)
        return fleet(t, age, **{n: untracked(i, age) for i, n in enumerate(NAMES)} if age else {})

    changes, decisions = fly(health, 6.0)
    for n in NAMES:
        assert changes[n] == [(1.3, Mode.HOVER, (Action.HOVER,)), (4.0, Mode.LANDING, (Action.LAND,))]
    events = dict(decisions)[1.3].events
    assert [e.level for e in events] == [logging.WARNING] * 3 and "mocap stale for 0.30 s: hover" in events[0].text
    assert "mocap stale for 3.00 s (≥ 3.0 s): land" in dict(decisions)[4.0].events[0].text


def test_mocap_back_before_the_timeout_resumes_planner_control():
    def health(t):  # a 0.6 s gap from t = 1 s
        age = t - 1.0 if 1.0 < t < 1.6 else 0.0
        return fleet(t, age, **{n: untracked(i, age) for i, n in enumerate(NAMES)} if age else {})

    changes, _ = fly(health, 6.0)
    for n in NAMES:
        assert changes[n] == [(1.3, Mode.HOVER, (Action.HOVER,)), (1.6, Mode.PLANNER, ())]


def test_one_body_lost_that_drone_hovers_then_lands_others_avoid_its_last_pose():
    def health(t):  # b's body is occluded from t = 1 s to t = 2.5 s, then tracked again
        return fleet(t, b=untracked(1, t - 1.0)) if 1.0 < t < 2.5 else fleet(t)

    changes, decisions = fly(health, 6.0)
    assert changes["b"] == [(1.3, Mode.HOVER, (Action.HOVER,)), (3.3, Mode.LANDING, (Action.LAND,))]
    assert changes["a"] == changes["c"] == []
    avoid = {t: d.avoid_last_pose for t, d in decisions}
    assert avoid[1.2] == frozenset() and avoid[1.3] == avoid[2.4] == frozenset({"b"}) and avoid[2.5] == frozenset()
    assert "body untracked for 0.30 s: hover, land in 2 s" in dict(decisions)[1.3].events[0].text


@pytest.mark.parametrize("failure", ["dead", "hung"])
def test_planner_dead_or_hung_that_drone_hovers_and_lands_the_rest_go_on(failure):
    def health(t):
        if t <= 1.0:
            return fleet(t)
        bad = (
            DroneHealth(position=(0.0, 0.0, 1.0), planner_alive=False, battery_pct=80.0)
            if failure == "dead"
            else DroneHealth(position=(0.0, 0.0, 1.0), planner_age_s=t - 1.0, battery_pct=80.0)
        )
        return fleet(t, a=bad)

    changes, decisions = fly(health, 6.0)
    onset = 1.1 if failure == "dead" else 1.6  # hung: no command for more than 0.5 s
    assert changes["a"] == [(onset, Mode.HOVER, (Action.HOVER,)), (onset + 2.0, Mode.LANDING, (Action.LAND,))]
    assert changes["b"] == changes["c"] == []
    text = dict(decisions)[onset].events[0].text
    assert text.startswith("PLANNER → HOVER: planner " + ("dead" if failure == "dead" else "silent for 0.60 s"))


def test_drone_silent_is_lost_others_avoid_it_and_it_lands_when_it_answers():
    def health(t):  # c stops answering at t = 1 s, answers again from t = 4 s; untracked from 3 s to 3.6 s
        link = t - 1.0 if 1.0 < t < 4.0 else 0.0
        tracked = not 3.0 < t < 3.6
        c = DroneHealth(
            position=(1.0, 0.0, 1.0),
            tracked=tracked,
            pose_age_s=0.0 if tracked else t - 3.0,
            link_age_s=link,
            battery_pct=80.0,
        )
        return fleet(t, c=c)

    changes, decisions = fly(health, 5.0)
    assert changes["c"] == [(2.6, Mode.LOST, ()), (4.0, Mode.LANDING, (Action.LAND,))]
    assert changes["a"] == changes["b"] == []
    avoid = {t: d.avoid_last_pose for t, d in decisions}
    assert avoid[3.2] == frozenset() and avoid[3.3] == avoid[3.5] == frozenset({"c"}) and avoid[3.6] == frozenset()
    lost = dict(decisions)[2.6].events[0]
    assert lost.level == logging.ERROR and lost.text == "PLANNER → LOST: silent for 1.6 s (> 1.5 s): lost"


def test_a_drone_lost_on_the_ground_comes_back_connected():
    def health(t):
        return fleet(t, a=DroneHealth(link_age_s=3.0 if t < 1.0 else 0.0))

    changes, _ = fly(health, 2.0, modes={"a": Mode.CONNECTED, "b": Mode.LANDED, "c": Mode.PLANNER})
    assert changes["a"] == [(0.0, Mode.LOST, ()), (1.0, Mode.CONNECTED, ())]


def test_battery_critical_lands_that_drone():
    def health(t):  # a's battery drains 20 %/s from 25 % at t = 0
        return fleet(t, a=DroneHealth(position=(0.0, 0.0, 1.0), battery_pct=25.0 - 20.0 * t))

    changes, decisions = fly(health, 2.0)
    assert changes["a"] == [(0.5, Mode.LANDING, (Action.LAND,))]  # 15 % at t = 0.5 s
    assert changes["b"] == changes["c"] == []
    assert dict(decisions)[0.5].events[0].text == "PLANNER → LANDING: battery 15 % ≤ 15 %: land"


def test_geofence_breach_stops_and_lands_that_drone():
    def health(t):  # b drifts along +x at 1 m/s from x = 1 m: out of the 2 m fence after t = 1 s
        return fleet(t, b=DroneHealth(position=(1.0 + t, 0.0, 1.0), battery_pct=80.0))

    changes, decisions = fly(health, 2.0, fence=FENCE)
    assert changes["b"] == [(1.1, Mode.LANDING, (Action.HOVER, Action.LAND))]
    assert changes["a"] == changes["c"] == []
    assert (
        dict(decisions)[1.1].events[0].text
        == "PLANNER → LANDING: outside the geofence at (2.10, 0.00, 1.00): stop and land"
    )
    # the ceiling too, and an untracked drone's held position is not judged
    over = FleetHealth({"a": DroneHealth(position=(0.0, 0.0, 2.6))})
    assert decide(0.0, {"a": Mode.PLANNER}, over, CFG, geofence=FENCE).modes["a"] == Mode.LANDING
    held = FleetHealth({"a": DroneHealth(position=(5.0, 0.0, 1.0), tracked=False, pose_age_s=0.1)})
    assert decide(0.0, {"a": Mode.PLANNER}, held, CFG, geofence=FENCE).modes["a"] == Mode.PLANNER


def test_ctrl_c_lands_all_a_second_ctrl_c_is_an_emergency():
    def health(t):
        return fleet(t, signals=0 if t < 1.0 else (1 if t < 2.0 else 2))

    modes = {"a": Mode.PLANNER, "b": Mode.HOVER, "c": Mode.LANDED}
    changes, decisions = fly(health, 3.0, modes=modes)
    for n in ("a", "b"):
        assert changes[n] == [(1.0, Mode.LANDING, (Action.LAND,)), (2.0, Mode.EMERGENCY, (Action.EMERGENCY,))]
    assert changes["c"] == []
    d = dict(decisions)
    assert [e.level for e in d[1.0].events] == [logging.WARNING] * 3 and d[1.0].events[0].drone is None
    assert d[2.0].events[0].level == logging.CRITICAL and "emergency" in d[2.0].events[0].text
    assert not d[1.5].events and not d[1.5].actions  # a signal is acted on once


def test_a_body_lost_hover_lands_even_if_the_body_comes_back():
    def health(t):
        return fleet(t, a=untracked(0, t)) if t < 0.5 else fleet(t)

    changes, _ = fly(health, 4.0)
    assert changes["a"] == [(0.3, Mode.HOVER, (Action.HOVER,)), (2.3, Mode.LANDING, (Action.LAND,))]


def test_a_hover_started_elsewhere_also_ends_in_a_landing():
    changes, _ = fly(lambda t: fleet(t), 3.0, modes={"a": Mode.HOVER, "b": Mode.TAKING_OFF, "c": Mode.LANDING})
    assert changes == {"a": [(2.0, Mode.LANDING, (Action.LAND,))], "b": [], "c": []}


def test_missing_health_is_an_error():
    with pytest.raises(ValueError, match="no health for drone"):
        decide(0.0, {"z": Mode.PLANNER}, fleet(0.0), CFG)


def test_mocap_back_but_a_body_still_lost_that_drone_lands():
    def health(t):  # the stream stalls from 1 s to 1.6 s; a's body stays untracked after it
        age = t - 1.0 if 1.0 < t < 1.6 else 0.0
        drones = {n: untracked(i, age) for i, n in enumerate(NAMES)} if age else {}
        if t > 1.0:
            drones["a"] = untracked(0, t - 1.0)
        return fleet(t, age, **drones)

    changes, _ = fly(health, 5.0)
    assert changes["a"] == [(1.3, Mode.HOVER, (Action.HOVER,)), (3.6, Mode.LANDING, (Action.LAND,))]  # 2 s after 1.6 s
    assert changes["b"] == [(1.3, Mode.HOVER, (Action.HOVER,)), (1.6, Mode.PLANNER, ())]

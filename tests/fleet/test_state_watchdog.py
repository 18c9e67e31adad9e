"""Mocap watchdogs: rate band, body age and latency, each reported once when raised and once when cleared."""

from __future__ import annotations

import numpy as np
import pytest

from fleet.hub.watchdog import MocapWatchdog, WatchdogConfig
from fleet.wire.messages import WatchdogKind
from planner.errors import InputError

MS = 1_000_000


def feed(wd: MocapWatchdog, t0_ms: float, seconds: float, hz: float, latency: float = 0.004, seen=(True, True)):
    """Frames at `hz` from t0 for `seconds`, evaluating every 100 ms; returns (end time [ns], all events)."""
    events = []
    period_ms, t_ms, next_eval = 1000.0 / hz, t0_ms, t0_ms
    while t_ms < t0_ms + seconds * 1000:
        wd.frame(int(t_ms * MS), latency, np.array(seen))
        if t_ms >= next_eval:
            events += wd.evaluate(int(t_ms * MS))[1]
            next_eval += 100
        t_ms += period_ms
    return int(t_ms * MS), events


def kinds(events):
    return [(e.kind, e.subject, e.active) for e in events]


def test_nothing_before_first_frame_and_quiet_at_120hz():
    wd = MocapWatchdog(2)
    r, ev = wd.evaluate(10**12)
    assert ev == [] and np.isnan(r.rate_hz) and np.isinf(r.age_s).all()
    end, ev = feed(wd, 0, 3.0, 120.0)
    assert ev == []
    r, _ = wd.evaluate(end)
    assert r.rate_hz == pytest.approx(120.0, abs=1.5)
    assert r.latency_s == pytest.approx(0.004)
    assert r.age_s.max() < 0.01


def test_rate_below_and_above_band():
    wd = MocapWatchdog(2)
    end, ev = feed(wd, 0, 2.0, 120.0)
    end, ev = feed(wd, end / MS, 2.0, 60.0)
    assert kinds(ev) == [(WatchdogKind.RATE, -1, True)]
    assert 55.0 < ev[0].value < 80.0 and ev[0].limit == 80.0  # raised as the window crosses the band
    end, ev = feed(wd, end / MS, 2.0, 120.0)
    assert kinds(ev) == [(WatchdogKind.RATE, -1, False)]
    end, ev = feed(wd, end / MS, 2.0, 200.0)
    assert kinds(ev) == [(WatchdogKind.RATE, -1, True)] and ev[0].limit == 140.0
    assert ev[0].value > 140


def test_stale_body_raised_once_and_cleared():
    wd = MocapWatchdog(2)
    end, _ = feed(wd, 0, 1.5, 120.0)
    end, ev = feed(wd, end / MS, 0.5, 120.0, seen=(True, False))
    assert kinds(ev) == [(WatchdogKind.BODY_AGE, 1, True)]
    assert 0.1 < ev[0].value <= 0.21 and ev[0].limit == 0.1
    _, ev = feed(wd, end / MS, 0.5, 120.0)
    assert kinds(ev) == [(WatchdogKind.BODY_AGE, 1, False)]


def test_mocap_stopping_raises_rate_and_every_age():
    wd = MocapWatchdog(3)
    end, _ = feed(wd, 0, 1.5, 120.0, seen=(True, True, True))
    r, ev = wd.evaluate(end + 1500 * MS)
    assert r.rate_hz == 0.0
    assert sorted(kinds(ev)) == [(WatchdogKind.RATE, -1, True)] + [(WatchdogKind.BODY_AGE, i, True) for i in range(3)]
    assert wd.evaluate(end + 1600 * MS)[1] == []  # on change only


def test_latency_median_over_window():
    wd = MocapWatchdog(2, WatchdogConfig(max_latency_s=0.01))
    end, ev = feed(wd, 0, 1.5, 120.0, latency=0.004)
    end, ev = feed(wd, end / MS, 1.5, 120.0, latency=0.03)
    assert kinds(ev) == [(WatchdogKind.LATENCY, -1, True)] and ev[0].value == pytest.approx(0.03)
    _, ev = feed(wd, end / MS, 1.5, 120.0, latency=0.004)
    assert kinds(ev) == [(WatchdogKind.LATENCY, -1, False)]


def test_config_is_checked():
    with pytest.raises(InputError, match="rate_band_hz"):
        WatchdogConfig(rate_band_hz=(140.0, 80.0))
    with pytest.raises(InputError, match="max_age_s"):
        WatchdogConfig(max_age_s=0.0)


def _walk(watch, frames, pending=()):
    """Feed (t [s], keys, positions) frames at their times; the trust per frame and every event."""
    trust, events = [], []
    for k, (t, keys, p) in enumerate(frames):
        tr, ev = watch.judge(int(t * 1e9), keys, np.array(p, float), np.ones(len(keys), bool), k in pending)
        trust.append(tr.tolist())
        events += [(round(t, 3), *e) for e in ev]
    return trust, events


def test_identity_swap_confirmed_where_the_drones_were():
    from fleet.hub.watchdog import IdentityConfig, IdentityWatch

    w = IdentityWatch(["a", "b"], IdentityConfig(confirm_s=0.5))
    a, b = (0.0, 0.0, 1.0), (0.6, 0.0, 1.0)
    frames = [(k / 100, [(1, "a"), (2, "b")], [a, b]) for k in range(10)]
    frames += [(0.10, [(1, "a"), (2, "b")], [b, a])]  # stale names: the ids already exchanged
    frames += [(0.10 + k / 100, [(2, "a"), (1, "b")], [a, b]) for k in range(1, 80)]  # new definitions
    trust, events = _walk(w, frames, pending={10})
    assert trust[10] == [False, False]  # names may be stale: nobody's pose used
    assert trust[11] == [False, False] and trust[-1] == [True, True]
    raised = [e for e in events if e[2]]
    assert [(e[1], e[3]) for e in raised] == [(0, "rigid body 1 'a' → 2 'a'"), (1, "rigid body 2 'b' → 1 'b'")]
    cleared = [e for e in events if not e[2]]
    assert [e[1] for e in cleared] == [0, 1] and all(0.6 <= e[0] <= 0.62 for e in cleared)  # 0.5 s after 0.11
    assert w.doubts() == {}


def test_identity_of_a_body_that_jumps_onto_another_is_never_confirmed_there():
    from fleet.hub.watchdog import IdentityWatch

    w = IdentityWatch(["a", "b"])
    a, b = (0.0, 0.0, 1.0), (0.6, 0.0, 1.0)
    frames = [(k / 100, [(1, "a"), (2, "b")], [a, b]) for k in range(10)]
    frames += [(0.1 + k / 100, [(1, "a"), (2, "b")], [b, a]) for k in range(300)]  # names swapped for good
    trust, events = _walk(w, frames)
    assert [(e[1], e[2], e[3]) for e in events] == [
        (0, True, "body jumped 0.60 m, onto b's pose"),
        (1, True, "body jumped 0.60 m, onto a's pose"),
    ]
    assert events[0][4] == pytest.approx(0.6)
    assert trust[-1] == [False, False] and set(w.doubts()) == {0, 1}  # 3 s later: still in doubt (they land)


def test_identity_holds_through_noise_a_short_loss_and_overdue_definitions():
    from fleet.hub.watchdog import IdentityConfig, IdentityWatch

    rng = np.random.default_rng(1)
    w = IdentityWatch(["a"])
    frames = [(k / 120, [(1, "a")], [(0.4 * k / 120 + rng.normal(0, 0.002), 0.0, 1.0)]) for k in range(240)]
    del frames[100:130]  # 0.25 s untracked, flying on at 0.4 m/s
    trust, events = _walk(w, frames)
    assert events == [] and all(t == [True] for t in trust)
    late = IdentityWatch(["a"], IdentityConfig(pending_s=0.25))
    frames = [(k / 100, [(1, "a")], [(0.0, 0.0, 1.0)]) for k in range(60)]
    trust, events = _walk(late, frames, pending=set(range(10, 60)))
    assert [(e[0], e[1], e[2]) for e in events] == [(0.36, 0, True)]  # overdue 0.25 s after the first pending
    assert "not read within 0.25 s" in events[0][3]

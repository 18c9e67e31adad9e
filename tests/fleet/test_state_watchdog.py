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

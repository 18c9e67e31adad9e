"""`--viewer` where no viewer comes up (no display, viewer closed): the flight's .rrd must still be whole."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from fleet.hub import recording
from fleet.hub.flight_log import FlightLog
from fleet.offline.replay import load_flight
from fleet.wire.messages import SwarmState

pytestmark = pytest.mark.timeout(60)


@pytest.mark.slow
def test_a_viewer_that_never_connects_costs_the_stream_not_the_file(tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(recording.rr, "spawn", lambda **kwargs: None)  # the viewer never starts
    path = tmp_path / "flight.rrd"
    log = FlightLog(path, ("tello1", "tello2"), 0, "viewer-test", r_cover=0.3, viewer=True)
    for k in range(3):
        pos = np.array([[0.1 * k, 0.0, 1.0], [0.5, 0.1 * k, 1.0]])
        state = SwarmState(
            k + 1,
            0,
            0,
            np.arange(2),
            pos,
            np.tile([0.0, 0, 0, 1], (2, 1)),
            np.zeros(2),
            np.zeros((2, 3)),
            np.ones(2, bool),
        )
        log.on_swarm(state, (k + 1) * 8_333_333)
    log.event(10**9, logging.WARNING, "test event")
    with caplog.at_level(logging.WARNING, logger="fleet.hub.recording"):
        log.close()  # must not raise although the gRPC sink never connected
    assert any("could not be flushed" in r.getMessage() for r in caplog.records)
    ok, text = recording.verify_rrd(path)
    assert ok, text
    back = load_flight(path)
    assert len(back.t_ns) == 3 and back.p[2, 0, 0] == pytest.approx(0.2) and back.p[2, 1, 1] == pytest.approx(0.2)
    assert [e[2] for e in back.events] == ["test event"]

"""The forgeries of a rogue bus client (issue 12), replayed during a dry run: first by a process holding no
certificate, then by one holding another drone's planner certificate (tello2's). None has an effect: tello1's
rc gate stays open, tello3's planner stays alive and counts no error, no failsafe fires, every drone flies the
normal mode sequence. An observer (read-only certificate) watches the planners' diagnostics meanwhile."""

from __future__ import annotations

import json
import math
import multiprocessing
import threading
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
import zenoh

from fleet.commands.dryrun.world import dry_run, mission_of
from fleet.wire import bus, certs
from fleet.wire.messages import DroneMode, PlannerDiag, SwarmState
from fleet.wire.modes import Mode

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]
NORMAL = ["CONNECTED", "TAKING_OFF", "PLANNER", "LANDING", "LANDED"]
FORGED_FRAME = 0xDEADBEEF
DRONES = ["tello1", "tello2", "tello3"]


def _swarm(nan_row: int | None = None) -> bytes:
    """A SwarmState of the dry run's 3 drones (ids 0..2) with a frame number no real one has; tello1 claimed at
    x = 3 m (a forged pose would steer it), optionally one tracked row at NaN (the planner crash of the issue)."""
    pos = np.array([[3.0, 0.0, 1.0], [0.0, 0.5, 1.0], [0.0, 1.0, 1.0]])
    if nan_row is not None:
        pos[nan_row] = (math.nan, 0.0, 1.0)
    return SwarmState(
        FORGED_FRAME,
        0,
        time.monotonic_ns(),
        np.arange(3),
        pos,
        np.tile([0.0, 0, 0, 1], (3, 1)),
        np.zeros(3),
        np.zeros((3, 3)),
        np.ones(3, bool),
    ).encode()


def forge(session: zenoh.Session, seconds: float) -> dict[str, int]:
    """The issue's forgeries for `seconds`: DroneMode LANDED for tello1 at 100 Hz, SwarmStates dealt to tello1,
    a NaN SwarmState to tello3 and on fleet/swarm, liveliness tokens for tello1 and a ghost."""
    sent = {"mode": 0, "turn": 0, "nan": 0, "tokens": 0}
    tokens = [session.liveliness().declare_token(bus.key_alive(n)) for n in ("tello1", "ghost")]
    sent["tokens"] = len(tokens)
    end, i = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        i += 1
        session.put(bus.key_mode("tello1"), DroneMode(0, Mode.LANDED, 10**6 + i, time.monotonic_ns()).encode())
        sent["mode"] += 1
        for _ in range(10):
            session.put(bus.key_turn("tello1"), _swarm())
            sent["turn"] += 1
        session.put(bus.key_turn("tello3"), _swarm(nan_row=2))
        session.put(bus.KEY_SWARM, _swarm(nan_row=2))
        sent["nan"] += 2
        time.sleep(0.01)
    for t in tokens:
        t.undeclare()
    return sent


def _raw(endpoint: str, tls: dict | None) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/timeout_ms", "500")
    if tls is not None:
        c.insert_json5("transport/link/tls", json.dumps(tls))
    return c


def no_certificate(endpoint: str, ca: str, seconds: float) -> dict[str, int]:
    """An outsider without a certificate: plain TCP and TLS without a client certificate, again and again; it
    forges whenever it gets a session (it never does)."""
    out = {"attempts": 0, "connected": 0}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for cfg in (_raw(endpoint.replace("tls/", "tcp/"), None), _raw(endpoint, {"root_ca_certificate": ca})):
            out["attempts"] += 1
            try:
                s = zenoh.open(cfg)
            except zenoh.ZError:
                continue
            out["connected"] += 1
            forge(s, 0.5)
            s.close()
    return out


class Watch:
    """An observer: every PlannerDiag by drone, and liveliness tokens as they come."""

    def __init__(self, endpoint: str, directory) -> None:
        self.session = bus.open_client(endpoint, certs_dir=directory, identity="observer", timeout_s=60.0)
        self.diags: dict[int, list[tuple[float, PlannerDiag]]] = {0: [], 1: [], 2: []}
        self.tokens: list[str] = []
        self._lock = threading.Lock()
        self._sub = self.session.declare_subscriber(bus.key_all("diag"), self._on_diag)
        self._alive = self.session.liveliness().declare_subscriber(
            bus.key_all("alive"), lambda s: self.tokens.append(f"{s.key_expr} {s.kind}"), history=True
        )

    def _on_diag(self, sample: zenoh.Sample) -> None:
        d = PlannerDiag.decode(sample.payload)
        with self._lock:
            self.diags.setdefault(d.drone_id, []).append((time.monotonic(), d))

    def between(self, drone: int, t0: float, t1: float) -> list[PlannerDiag]:
        with self._lock:
            return [d for t, d in self.diags[drone] if t0 <= t <= t1]

    def flying(self, drone: int) -> bool:
        with self._lock:
            return bool(self.diags[drone]) and self.diags[drone][-1][1].enabled


def test_forgeries_during_a_dry_run_have_no_effect(tmp_path):
    directory = tmp_path / "certs"
    certs.create(directory, DRONES)
    hub = bus.free_endpoint()
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        # On this shared 2-core machine at load 8–20 a dry run (main's code too) sees a drone link silent for the
        # lab's 1.5 s and the mocap stream stale for its 0.25 s now and then, and hovers the fleet: those limits
        # are relaxed here, as they are not what this test is about; the planner's (forgeries could kill or
        # hang one) stays the dry run's.
        run = pool.submit(
            dry_run,
            3,
            tmp_path / "run",
            mission=mission_of("S", 3, hold_s=18.0),
            hub=hub,
            certs_dir=directory,
            failsafe={"link_timeout_s": 5.0, "mocap_stale_s": 1.0, "pose_stale_s": 1.0},
        )
        watch = Watch(hub, directory)
        try:
            deadline = time.monotonic() + 90
            while not all(watch.flying(i) for i in range(3)) and time.monotonic() < deadline and not run.done():
                time.sleep(0.1)
            assert all(watch.flying(i) for i in range(3)), "the drones never flew under their planners"
            t_a = time.monotonic()
            outsider = no_certificate(hub, str(directory / "ca.pem"), 2.0)
            rogue = bus.open_client(hub, certs_dir=directory, identity="planner-tello2")
            try:
                inside = forge(rogue, 3.0)
            finally:
                rogue.close()
            time.sleep(1.0)
            t_c = time.monotonic()
            tokens = list(watch.tokens)
        finally:
            s = run.result()
            watch.session.close()
    print(
        json.dumps(
            {
                "outsider": outsider,
                "tello2_cert": inside,
                "diags_during": {i: len(watch.between(i, t_a, t_c)) for i in range(3)},
            }
        )
    )
    assert outsider["attempts"] >= 2 and outsider["connected"] == 0
    assert inside["mode"] >= 100 and inside["turn"] >= 1000 and inside["nan"] >= 200
    assert s["failsafe_events"] == [], s["failsafe_events"]  # first: it says why a gate closed, if one did
    for drone in range(3):
        during = watch.between(drone, t_a, t_c)
        assert len(during) >= 20 * (t_c - t_a) * 0.5, (drone, len(during))  # alive, ticking at ≈ 20 Hz
        assert all(d.enabled for d in during), drone  # no forged LANDED closed a gate
        assert all(d.frame != FORGED_FRAME & 0xFFFFFFFF for d in during)  # no forged state was planned on
        assert all(d.errors == 0 and d.malformed == 0 for d in during)  # nothing forged even reached it
        assert sum(not d.stale for d in during) >= 0.8 * len(during)
    assert not any("ghost" in t for t in tokens)
    assert sum("fleet/alive/tello1 SampleKind.PUT" in t for t in tokens) == 1  # the real planner's token only
    assert s["modes"] == {n: NORMAL for n in DRONES}, s["modes"]
    assert s["collisions"] == 0 and s["exit_code"] == 0

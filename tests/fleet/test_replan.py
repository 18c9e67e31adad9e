"""The session's short flight (3 drones, letter S; tests/fleet/conftest.py) replayed: every planner tick replans
to the same rc; a tampered frame is caught and named; a what-if moves the commands; a tick is explained with the
planner's own terms; the view a lab reads (units, named modes, events); bad input is one line and exit 2."""

from __future__ import annotations

import copy
import json
import socket

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import LazyChunkStream, RrdReader

from fleet.cli import main
from fleet.hub import recording
from fleet.offline import replan
from fleet.offline.replay import VIEWER_PORT
from fleet.wire.modes import Mode
from planner.candidates import candidate_inputs
from planner.plan import TERMS

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


@pytest.fixture(scope="module")
def flight(short_flight):
    """The session's short flight (tests/fleet/conftest.py): every drone flew the mission under its planner."""
    s = short_flight.summary
    assert s["exit_code"] == 0 and all("PLANNER" in m for m in s["modes"].values()), s["modes"]
    return short_flight.rrd, s


@pytest.fixture(scope="module")
def rec(flight):
    return replan.load_inputs(flight[0])


def _one_line_error(capsys, argv, *needles):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err
    return err


def test_dry_run_replans_with_identical_rc_in_every_tick(flight, rec, capsys):
    v = replan.verify(rec)
    assert v.ticks == rec.tick_count > 3 * 20 * 6  # every drone ticks at 20 Hz through the hold at least
    assert v.first_difference is None and v.identical == v.ticks
    assert v.stale < v.ticks // 10
    alone = replan.verify(rec, batch=False)  # each tick alone, as its planner ran it
    assert alone.identical == v.ticks and alone.first_difference is None
    assert main(["replay", str(flight[0]), "--replan"]) == 0
    assert f"identical rc in {v.ticks} (100.0 %)" in capsys.readouterr().out


def test_a_recording_cut_short_replans_up_to_the_cut(flight, rec, tmp_path, capsys, caplog):
    """The manager killed mid-flight leaves its recording ending in part of a message: --replan reads and replans
    the ticks before the cut, all identical, and says the file was cut."""
    data = flight[0].read_bytes()
    cut = tmp_path / "cut.rrd"
    for at in (len(data) * 9 // 20, len(data) * 3 // 5 + 5, len(data) * 3 // 4 + 11):  # in the columns and the ticks
        cut.write_bytes(data[:at])
        caplog.clear()
        part = replan.load_inputs(cut)
        assert 0 < part.tick_count < rec.tick_count, at
        v = replan.verify(part)
        assert v.first_difference is None and v.identical == v.ticks == part.tick_count, at
        assert any("cut short" in r.getMessage() and str(cut) in r.getMessage() for r in caplog.records)
    assert main(["replay", str(cut), "--replan"]) == 0
    assert f"identical rc in {v.ticks} (100.0 %)" in capsys.readouterr().out


def _tamper(src, dst, row, drone, delta):
    """A copy of the recording whose world/drones row `row` has drone `drone` moved by `delta` [m]."""
    n = len(replan.load_inputs(src).names)
    t, pos = replan._column(replan._chunks(src)["/world/drones"], "Points3D:positions", 3 * n)
    pos = pos.reshape(-1, n, 3).copy()
    pos[row, drone] += delta
    entry = RrdReader(str(src)).recordings()[0]
    patch = dst.with_name("patch.rrd")
    stream = rr.RecordingStream(entry.application_id, recording_id=entry.recording_id)
    stream.save(str(patch))
    stream.send_columns(
        "world/drones",
        indexes=[rr.TimeColumn("flight_time", duration=t.astype("timedelta64[ns]"))],
        columns=rr.Points3D.columns(positions=pos.reshape(-1, 3)).partition([n] * len(t)),
    )
    recording.close(stream)
    kept = RrdReader(str(src)).store().stream().drop(content="/world/drones")
    LazyChunkStream.merge(kept, RrdReader(str(patch)).store().stream()).write_rrd(
        str(dst), application_id=entry.application_id, recording_id=entry.recording_id
    )


def _decision_moves(rec, i, k, delta) -> bool:
    """Whether drone i's tick k decides otherwise when its frame has drone i moved by `delta` (replanned alone)."""
    d = rec.ticks[i][k][1]
    moved = copy.copy(rec)
    moved.p = rec.p.copy()
    moved.p[rec.frame_row[d.frame], i] += delta
    core = replan._core(moved, moved.setups[rec.names[i]])
    return replan._same(replan.replan_tick(core, moved, d), d) is not None


def test_a_tampered_frame_is_caught_and_named(flight, rec, tmp_path, capsys):
    delta = np.array([0.6, -0.6, 0.0], np.float32)
    used: dict[int, list[tuple[int, int]]] = {}
    for i, ticks in enumerate(rec.ticks):
        for k, (_, d) in enumerate(ticks):
            used.setdefault(d.frame, []).append((i, k))
    # a frame one tick alone planned on, late in the flight, where the move changes that tick's decision (a drone
    # holding its place in the letter may keep its candidate and rc however far it is moved)
    i, k = next(
        v[0]
        for f, v in sorted(used.items())
        if len(v) == 1
        and not rec.ticks[v[0][0]][v[0][1]][1].stale
        and rec.ticks[v[0][0]][v[0][1]][1].choice >= 0
        and rec.ticks[v[0][0]][v[0][1]][0] > rec.ticks[v[0][0]][len(rec.ticks[v[0][0]]) // 2][0]
        and _decision_moves(rec, *v[0], delta)
    )
    d = rec.ticks[i][k][1]
    bad = tmp_path / "tampered.rrd"
    _tamper(flight[0], bad, rec.frame_row[d.frame], i, delta)
    v = replan.verify(replan.load_inputs(bad))
    assert v.identical == v.ticks - 1
    assert v.first_difference.startswith(f"{rec.names[i]} tick {d.seq} (frame {d.frame},"), v.first_difference
    assert main(["replay", str(bad), "--replan"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{rec.names[i]} tick {d.seq} (frame {d.frame}," in err


def test_what_if_repulsion_gain_moves_the_commands(flight, rec, tmp_path, capsys):
    same = replan.what_if(rec, replan.changed_params(rec, None, []))
    # the recorded parameters reproduce every command (rc exactly, v_cmd to the diagnostics' float32)
    assert all(np.all(drc == 0) for drc in same.drc) and max(float(dv.max()) for dv in same.dv) < 1e-6
    div = replan.what_if(rec, replan.changed_params(rec, None, ["k_a=120"]))
    s = div.summary()
    assert max(d["max_dv"] for d in s["drones"].values()) > 0.02
    assert len(s["largest"]) == 5 and s["largest"][0]["dv"] == max(d["max_dv"] for d in s["drones"].values())
    out = tmp_path / "what-if"
    assert main(["replay", str(flight[0]), "--replan", "--param", "k_a=120", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "largest divergence:" in text and all(n in text for n in rec.names)
    assert recording.verify_rrd(out / "comparison.rrd")[0]
    assert (out / "divergence.png").stat().st_size > 10_000
    back = json.loads((out / "what_if.json").read_text())
    assert back["largest"][0]["dv"] == pytest.approx(s["largest"][0]["dv"])
    arrows = replan._chunks(out / "comparison.rrd")
    assert {f"/world/drones/{n}/{kind}" for n in rec.names for kind in ("recorded", "replanned")} <= set(arrows)


def test_drone_at_explains_the_tick_with_the_planners_own_terms(flight, rec, capsys):
    i = 1
    t_ns, d = next((t, d) for t, d in rec.ticks[i][len(rec.ticks[i]) // 2 :] if not d.stale and d.choice >= 0)
    at = t_ns / 1e9 + 1e-4
    assert replan.tick_at(rec, rec.names[i], at)[1].seq == d.seq
    ex = replan.explain_tick(rec, d)
    cands = ex["candidates"]
    params = rec.setups[rec.names[i]].params
    assert len(cands) == len(candidate_inputs(params.n_a, params.delta_u, params.u_max)) > 1
    chosen = cands[d.choice]
    for k, name in enumerate(TERMS):  # the planner's own terms of its choice (PlannerDiag, float32)
        assert chosen[name] == pytest.approx(d.terms[k], rel=1e-4, abs=1e-5), name
    q = np.array([c["q"] for c in cands])
    assert int(np.argmax(q)) == d.choice and q.max() == pytest.approx(d.q_peak, rel=1e-5)
    assert q.sum() == pytest.approx(1.0, abs=1e-5)
    assert ex["replanned"]["rc"] == list(d.rc) and ex["replanned"]["choice"] == d.choice
    k = min(rec.setups[rec.names[i]].k, len(rec.names) - 1)
    assert len(ex["neighbours"]) == k and all(nb["drone"] != rec.names[i] for nb in ex["neighbours"])
    assert main(["replay", str(flight[0]), "--drone", rec.names[i], "--at", f"{at:.4f}"]) == 0
    text = capsys.readouterr().out
    assert f"{rec.names[i]} tick {d.seq} on mocap frame {d.frame}" in text
    assert f"recorded: candidate {d.choice}," in text and f"rc {tuple(d.rc)}" in text
    assert sum(1 for line in text.splitlines() if line.startswith("│")) == len(cands)  # one table row each


def test_the_view_separates_units_names_modes_and_covers_every_event(flight, rec):
    ent = recording.read_entities(flight[0])
    names = rec.names
    # no view mixes units: every time series entity has one unit, and each view shows one kind
    series = [k for k, chunks in ent.items() if any("Scalars:scalars" in c for c in chunks)]
    kinds = {k.rsplit("/", 1)[-1] for k in series if k.startswith(("/commands/", "/metrics/"))}
    assert kinds <= set(recording.UNITS) and {"sticks", "velocity", "plan_ms", "d_min", "order"} <= kinds
    assert not any(k.startswith("/modes/") for k in series)  # modes are named states, not numbers

    def views(container):
        for c in getattr(container, "contents", ()) or ():
            if hasattr(c, "origin"):
                yield c
            else:
                yield from views(c)

    bp = recording.flight_blueprint(names)
    checked = 0
    for view in views(bp.root_container):
        if type(view).__name__ != "TimeSeriesView":
            continue
        patterns = [view.contents] if isinstance(view.contents, str) else list(view.contents)
        patterns = [str(x).replace("$origin", str(view.origin)) for x in patterns]
        shown = [
            k
            for k in series
            if any(k == pat or (pat.endswith("/**") and (k == pat[:-3] or k.startswith(pat[:-2]))) for pat in patterns)
        ]
        units = {recording.UNITS[k.rsplit("/", 1)[-1]] for k in shown}
        assert shown and len(units) == 1, (view.name, shown)
        checked += 1
    assert checked == 2 + 3 * len(names)  # rates, distance, and three unit panels per drone
    sticks = next(c for c in ent[f"/commands/{names[0]}/sticks"] if "SeriesLines:names" in c)
    assert sticks["SeriesLines:names"][0] == list(recording.STICKS)
    assert "LineStrips3D:strips" in ent["/world/geofence"][0] and not any(
        "Boxes3D" in k for c in ent["/world/geofence"] for k in c
    )
    # modes: named per drone, on the labels, and every change an event at its time
    changes = []
    for n in names:
        for c in ent[f"/modes/{n}"]:
            changes += [(t, n, txt[0]) for t, txt in zip(c["flight_time"], c["TextLog:text"], strict=True)]
    assert {m for _, _, m in changes} <= {m.name for m in Mode} and len(changes) >= 5 * len(names)
    mode_events = {
        (t, txt[0]) for c in ent["/events/modes"] for t, txt in zip(c["flight_time"], c["TextLog:text"], strict=True)
    }
    for t, n, m in changes:
        assert any(et == t and e.startswith(f"{n}: ") and e.endswith(f"→ {m}") for et, e in mode_events), (t, n, m)
    labels = [lab for c in ent["/world/drones"] if "Points3D:labels" in c for lab in c["Points3D:labels"]]
    assert any(f"{names[0]} PLANNER" in row for row in labels) and any(f"{names[0]} LANDED" in row for row in labels)
    # events: the pre-flight result as one entry, every mission step
    events = [txt[0] for c in ent["/events"] for txt in c["TextLog:text"]]
    pre = [e for e in events if e.startswith("pre-flight")]
    assert len(pre) == 1 and pre[0].startswith("pre-flight PASS") and pre[0].count("\n") >= 1 + 5 * len(names)
    steps = sorted({m.phase_index for m in rec.missions.values() if m.phase_index >= 0})
    for step in steps:
        assert any(e.startswith(f"mission step {step}:") for e in events), (step, events)
    assert any(e.startswith("mission step") and "form S" in e for e in events)


def test_bad_input_is_one_line_and_exit_2(flight, rec, tmp_path, capsys):
    f = str(flight[0])
    text = tmp_path / "notes.rrd"
    text.write_text("not a recording\n")
    _one_line_error(capsys, ["replay", str(text), "--replan"], "notes.rrd")
    _one_line_error(capsys, ["replay", str(tmp_path / "missing.rrd"), "--replan"], "no such recording")
    old = tmp_path / "old.rrd"  # a recording without planner ticks (as written before they were logged)
    from fleet.hub.flight_log import FlightLog

    log = FlightLog(old, ("a", "b"), 0, "old", r_cover=0.3)
    log.close()
    kept = RrdReader(str(old)).store().stream().drop(content=["/inputs/**", "/planner/**"])
    older = tmp_path / "older.rrd"
    kept.write_rrd(str(older), application_id="tello_fleet", recording_id="old")
    _one_line_error(capsys, ["replay", str(older), "--replan"], "older.rrd", "no planner ticks")
    _one_line_error(capsys, ["replay", f, "--drone", "tello9", "--at", "5"], "tello9", "tello1")
    _one_line_error(capsys, ["replay", f, "--replan", "--param", "k_q=3"], "k_q")
    _one_line_error(capsys, ["replay", f, "--replan", "--preset", "nope"], "nope")
    _one_line_error(capsys, ["replay", f, "--drone", rec.names[0], "--at", "9999"], "9999", "outside")
    _one_line_error(capsys, ["replay", f, "--drone", rec.names[0]], "--at")


def test_replay_says_why_no_viewer_opened(flight, monkeypatch, capsys):
    f = str(flight[0])
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    _one_line_error(capsys, ["replay", f], "no display", "--report", "--web")
    monkeypatch.setenv("DISPLAY", ":99")
    with socket.socket() as busy:
        busy.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
        try:
            busy.bind(("127.0.0.1", VIEWER_PORT))
        except OSError:
            pass  # something holds it already: the viewer must be refused just the same
        busy.listen()
        _one_line_error(capsys, ["replay", f], f"port {VIEWER_PORT} is busy", "--report", "--web")


def test_resim_puts_the_batch_metrics_beside_the_recorded_ones(flight, capsys, tmp_path):
    assert main(["replay", str(flight[0]), "--resim", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "re-flown" in text and "S entering (max)" in text
    back = json.loads((tmp_path / "resim.json").read_text())
    assert back["resim"]["collisions"] == 0 and back["resim"]["shapes"][0]["label"] == "S"
    flown, flew = back["resim"]["shapes"][0], back["recorded"]["shapes"][0]
    assert abs(flown["entering_rate_max"] - flew["entering_rate_max"]) <= 1 / 3 + 1e-9  # one drone of three
    assert abs(flown["coverage_rate_max"] - flew["coverage_rate_max"]) < 0.25
    assert abs(back["resim"]["d_min"] - back["recorded"]["d_min"]) < 0.1

"""The mocap seam: kinds by name, libmotioncapture's backends as the installed wheel has them, its worker's
records, and its mock backend read through the worker process."""

from __future__ import annotations

import io
import math
import time

import pytest

from mocap import lmc
from mocap.errors import MocapInputError
from mocap.frame_source import SourceSpec
from mocap.kinds import KINDS, check, open_source

motioncapture = pytest.importorskip("motioncapture")


def test_kinds_table_and_refusals_name_the_culprit():
    assert set(KINDS) == {"natnet", "libmotioncapture"}
    with pytest.raises(MocapInputError, match="kind 'vicon' is not one of natnet, libmotioncapture"):
        check(SourceSpec(kind="vicon"))
    with pytest.raises(MocapInputError, match=r"'nokov' is not a backend of the installed motioncapture"):
        open_source(SourceSpec(kind="libmotioncapture", system="nokov"))


def test_installed_backends_agree_with_the_package_itself():
    """The backends read from the extension's type names against what motioncapture.connect does: an unknown
    one raises before any I/O, a known one tries to connect (settings chosen so it fails at once or returns)."""
    _, names = lmc.installed()
    assert {"mock", "optitrack"} <= names
    for system in lmc.BACKENDS:
        if system in names:
            continue
        with pytest.raises(RuntimeError, match="Unknown motion capture type"):
            motioncapture.connect(system, {})
    assert motioncapture.connect("mock", {"rigid_bodies": "a(1,2,3,1,0,0,0)"}).rigidBodies["a"].name == "a"
    with pytest.raises(RuntimeError) as exc:  # known: fails on its address, not on its type
        motioncapture.connect("optitrack", {"hostname": "not an address"})
    assert "Unknown motion capture type" not in str(exc.value)


def test_worker_records_round_trip_and_refuse_damage():
    bodies = [("tello1", (0.0, 1.0, 2.0, 0.0, 0.0, 0.0, 1.0)), ("ü" * 200, (1.5,) * 7)]
    raw = lmc.encode_record(1, 123, bodies) + lmc.encode_record(2, 5, text="boom") + lmc.encode_record(0, 7)
    got = list(lmc.read_records(io.BytesIO(raw)))
    assert got[0][0] == 1 and got[0][1] == 123 and got[0][2][0] == bodies[0]
    assert got[0][2][1][0] == ("ü" * 200).encode()[:255].decode("utf-8", "replace")  # names cut at 255 bytes
    assert got[1] == (2, 5, "boom") and got[2] == (0, 7, [])
    with pytest.raises(MocapInputError, match="cut short"):
        list(lmc.read_records(io.BytesIO(lmc.encode_record(1, 1, bodies)[:-5])))
    bad = bytearray(lmc.encode_record(1, 1, bodies))
    bad[4] = 9  # version
    with pytest.raises(MocapInputError, match="record version 9"):
        list(lmc.read_records(io.BytesIO(bytes(bad))))
    short = bytearray(lmc.encode_record(1, 1, bodies))
    short[6] = 3  # claims three bodies
    with pytest.raises(MocapInputError, match="shorter than its count"):
        list(lmc.read_records(io.BytesIO(bytes(short))))


def test_mock_backend_through_the_worker_process():
    spec = SourceSpec(
        kind="libmotioncapture",
        system="mock",
        up_axis="y",  # the mock's poses read as Motive's Y-up stream: turned into the Z-up world
        options={"rigid_bodies": "tello1(0,1,2,1,0,0,0);tello2(1,0.5,-3,0.7071068,0,0.7071068,0)", "frequency": "100"},
    )
    source = open_source(spec)
    frames = []
    try:
        source.connect(5.0)
        source.start(lambda f, ns: frames.append((f, ns)))
        deadline = time.monotonic() + 5.0
        while len(frames) < 30 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        source.close()
    n = len(frames)
    assert n >= 30 and source.stats.frames >= n
    f, ns = frames[-1]
    assert [b.name for b in f.bodies] == ["tello1", "tello2"] and [b.id for b in f.bodies] == [1, 2]
    assert f.bodies[0].position == pytest.approx((0.0, -2.0, 1.0))  # (x, y, z) Y-up -> (x, -z, y)
    assert f.bodies[1].position == pytest.approx((1.0, 3.0, 0.5))
    assert f.bodies[1].quaternion == pytest.approx((0.0, 0.0, 0.7071068, 0.7071068))  # a yaw about Y -> about z
    assert all(b.tracked for b in f.bodies) and math.isnan(f.latency_s)
    assert [fr.number for fr, _ in frames] == list(range(frames[0][0].number, frames[0][0].number + n))
    gaps = [(b[1] - a[1]) * 1e-9 for a, b in zip(frames, frames[1:], strict=False)]
    assert 0.005 < sorted(gaps)[len(gaps) // 2] < 0.03  # the mock sleeps 10 ms a frame
    assert f.timestamp == pytest.approx(ns * 1e-9)
    assert source.bodies() == {1: "tello1", 2: "tello2"}
    time.sleep(0.1)
    assert len(frames) == n  # nothing after close


def test_a_silent_server_is_refused_within_the_timeout():
    """libmotioncapture's optitrack backend waits for Motive with no timeout, holding the GIL: in the worker
    process this costs nothing but the worker, killed at the timeout."""
    source = open_source(SourceSpec(kind="libmotioncapture", system="optitrack", command_port=9))
    t0 = time.monotonic()
    with pytest.raises(MocapInputError, match=r"libmotioncapture optitrack at 127\.0\.0\.1 did not answer within 1 s"):
        source.connect(1.0)
    assert time.monotonic() - t0 < 3.0

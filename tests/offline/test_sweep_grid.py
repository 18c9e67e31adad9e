"""`tello-fleet sweep`'s grid: --param lists and ranges, the runs a plan expands to and their content identity, and
bad input (one line naming it, exit 2) before any run starts."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from fleet import cli
from fleet.offline.sweep import grid, task
from planner.errors import InputError


def test_a_list_and_a_range_give_their_values():
    assert grid.parse_axis("k_a=20, 30,40") == grid.Axis("k_a", (20.0, 30.0, 40.0))
    axis = grid.parse_axis("t_eval=0.1:0.5:5")
    assert axis.values == (0.1, 0.2, 0.3, 0.4, 0.5) and axis.span == (0.1, 0.5)  # 0.30000000000000004 → 0.3
    assert grid.parse_axis("n_a=4:8:3").values == (4, 6, 8) and all(type(v) is int for v in (4, 6, 8))
    assert grid.parse_axis("t_eval=none,0.5").values == (None, 0.5)
    assert grid.parse_axis("k_a=3:3:1").values == (3.0,)
    assert grid.parse_axis("k_ro=8:2:2").values == (8.0, 2.0)


@pytest.mark.parametrize(
    ("text", "culprit"),
    [
        ("k_x=1,2", "unknown GRF parameter 'k_x'"),
        ("k_a=", "--param 'k_a=' has no values: the grid is empty"),
        ("k_a= , ,", "has no values"),
        ("k_a=1:2:0", "needs n ≥ 1, got n = 0"),
        ("k_a=1:2:-3", "needs n ≥ 1, got n = -3"),
        ("k_a=1:2", "a range is lo:hi:n"),
        ("k_a=1:2:x", "two numbers and a whole number"),
        ("k_a=0:inf:3", "must be finite"),
        ("k_a=fast", "cannot read 'fast' as a number"),
        ("n_a=1:2:3", "'n_a'"),
        ("k_a", "must look like NAME=a,b,c or NAME=lo:hi:n"),
    ],
)
def test_bad_params_are_named(text, culprit):
    with pytest.raises(InputError, match=None) as info:
        grid.parse_axis(text)
    assert culprit in str(info.value)


def test_runs_are_grf_settings_times_baselines_robots_and_seeds():
    axes = (grid.parse_axis("k_a=20,30,40"), grid.parse_axis("t_eval=0.3:0.5:2"))
    plan = grid.Plan("butterfly", ("grf", "olfati-saber"), (50,), (0, 1, 2), axes, duration=1.0)
    specs = grid.expand(plan, "c0ffee")
    assert plan.count() == len(specs) == (3 * 2 + 1) * 3
    assert len({s.run_id for s in specs}) == len(specs)
    grf = [s for s in specs if s.method == "grf"]
    assert {dict(s.overrides)["k_a"] for s in grf} == {20.0, 30.0, 40.0}
    assert all(s.preset == "sim2-cal" and s.robots == 50 and s.duration == 1.0 for s in grf)
    assert [s.overrides for s in specs if s.method == "olfati-saber"] == [(), (), ()]


def test_identity_is_the_content():
    """k_a = 30 is sim2-cal's own value: the same run as no --param; another code version is another run."""
    plain = grid.expand(grid.Plan("butterfly", ("grf",), (None,), (0, 1)), "c0ffee")
    swept = grid.expand(grid.Plan("butterfly", ("grf",), (50,), (0, 1), (grid.parse_axis("k_a=30,31"),)), "c0ffee")
    assert [s.run_id for s in plain] == [s.run_id for s in swept if s.overrides == (("k_a", 30.0),)]
    assert not {s.run_id for s in plain} & {s.run_id for s in swept if s.overrides == (("k_a", 31.0),)}
    other = grid.expand(grid.Plan("butterfly", ("grf",), (None,), (0, 1)), "beef00")
    assert not {s.run_id for s in plain} & {s.run_id for s in other}
    same = grid.Plan("butterfly", ("grf",), (None,), (0,), (grid.parse_axis("k_a=30:30:3"),))
    assert len(grid.expand(same, "c0ffee")) == 1  # three equal values are one run


def test_a_random_sample_draws_within_the_ranges_reproducibly():
    axes = (grid.parse_axis("k_a=10:50:2"), grid.parse_axis("n_a=4,6,8"), grid.parse_axis("t_eval=0.2:0.8:3"))
    plan = grid.Plan("butterfly", ("grf",), (50,), (0,), axes, sample=200, sample_seed=7)
    settings = plan.settings()
    assert settings == grid.Plan("butterfly", ("grf",), (50,), (0,), axes, sample=200, sample_seed=7).settings()
    k_a = np.array([s["k_a"] for s in settings])
    assert 10 <= k_a.min() < 15 and 45 < k_a.max() <= 50 and len(set(k_a)) == 200
    assert {s["n_a"] for s in settings} == {4, 6, 8}
    assert all(0.2 <= s["t_eval"] <= 0.8 for s in settings)
    assert plan.count() == 200


def test_the_code_version_is_the_sources_hash():
    version = task.code_version()
    assert len(version) == 12 and int(version, 16) >= 0


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    ("args", "culprit"),
    [
        (["--param", "k_x=1,2"], "unknown GRF parameter 'k_x'"),
        (["--param", "k_a="], "the grid is empty"),
        (["--param", "k_a=1:2:0"], "needs n ≥ 1, got n = 0"),
        (["--param", "k_a=1,2", "--param", "k_a=3"], "--param k_a is given twice"),
        (["--methods", ","], "--methods is empty: the grid is empty"),
        (["--methods", "grf,boids"], "unknown method 'boids'"),
        (["--robots", "50,x"], "--robots '50,x'"),
        (["--param", "k_a=-1,1"], "GRF parameter 'k_a' must be positive"),
        (["--preset", "sim9"], "unknown GRF preset 'sim9'"),
        (["--scheduler", "localhost:8786"], "--scheduler 'localhost:8786': expected tcp://HOST:PORT"),
        (["--scheduler", "tcp://127.0.0.1:99999"], "--scheduler 'tcp://127.0.0.1:99999'"),
        (["--seeds", "2001", "--param", "k_a=1:50:5"], "10,005 runs, more than 10,000: add --yes"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, culprit, tmp_path, capsys):
    code = cli.main(["sweep", "butterfly", "--duration", "1", "--out", str(tmp_path / "s"), *args])
    err = capsys.readouterr().err
    assert code == 2 and culprit in err and err.count("\n") == 1, err


def test_a_scheduler_that_does_not_answer_is_named(tmp_path, capsys):
    address = f"tcp://127.0.0.1:{_closed_port()}"
    code = cli.main(["sweep", "butterfly", "--duration", "1", "--out", str(tmp_path), "--scheduler", address])
    err = capsys.readouterr().err
    assert code == 2 and f"--scheduler {address}: no Dask scheduler answered within 10 s" in err
    assert err.count("\n") == 1, err


def test_report_of_a_directory_without_rows_is_named(tmp_path, capsys):
    assert cli.main(["sweep", "--report", str(tmp_path)]) == 2
    assert "no rows" in capsys.readouterr().err
    assert cli.main(["sweep", "--report", str(tmp_path / "none")]) == 2
    assert "no such directory" in capsys.readouterr().err

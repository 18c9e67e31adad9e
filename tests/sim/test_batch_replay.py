"""A batch run's run.rrd carries its input log: replay --replan re-decides every step identically, --resim with the
recorded parameters reproduces the run's metrics, a what-if moves its commands; sim_backend imports no fleet."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from fleet.cli import main

pytestmark = pytest.mark.timeout(180)


@pytest.fixture(scope="module")
def run_rrd(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    assert main(["sim", "letters", "--robots", "4", "--shape", "S", "--duration", "10", "--out", str(out)]) == 0
    return out


def test_run_rrd_replans_every_step_identically(run_rrd, capsys):
    capsys.readouterr()
    assert main(["replay", str(run_rrd / "run.rrd"), "--replan"]) == 0
    assert (
        "200 steps of 4 robots replanned, identical decisions in 800 robot-steps (100.0 %)" in capsys.readouterr().out
    )


def test_resim_with_the_recorded_parameters_reproduces_the_run(run_rrd, tmp_path, capsys):
    assert main(["replay", str(run_rrd / "run.rrd"), "--resim", "--out", str(tmp_path)]) == 0
    back = json.loads((tmp_path / "resim.json").read_text())
    assert back["resim"] == back["recorded"]  # same start, shapes, parameters and dynamics: the same flight
    run = json.loads((run_rrd / "summary.json").read_text())
    assert back["recorded"]["d_min"] == run["d_min"] and back["recorded"]["shapes"][0]["label"] == "S"
    assert main(["replay", str(run_rrd / "run.rrd"), "--resim", "--param", "k_a=2"]) == 0
    assert "k_a=2" in capsys.readouterr().out


def test_what_if_on_a_run_moves_the_commands(run_rrd, tmp_path, capsys):
    assert main(["replay", str(run_rrd / "run.rrd"), "--replan", "--param", "k_a=120", "--out", str(tmp_path)]) == 0
    back = json.loads((tmp_path / "what_if.json").read_text())
    assert max(d["max_dv"] for d in back["drones"].values()) > 0.02 and len(back["drones"]) == 4


def test_sim_backend_imports_nothing_from_fleet():
    code = (
        "import importlib, pkgutil, sys, sim_backend\n"
        "for m in pkgutil.iter_modules(sim_backend.__path__): importlib.import_module('sim_backend.' + m.name)\n"
        "import sim_backend.outputs as o, viz.rrd, viz.plots\n"
        "bad = sorted(n for n in sys.modules if n == 'fleet' or n.startswith('fleet.'))\n"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr

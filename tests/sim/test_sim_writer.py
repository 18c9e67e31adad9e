"""sim_backend.outputs.Writer: jobs run in spawned processes; an error comes back; the jobs a dead process did
not report are done here instead."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from sim_backend.outputs import Writer


def append(path: Path, text: str) -> None:
    with open(path, "a") as fh:
        fh.write(f"{text} {os.getpid()}\n")


def wait_and_append(path: Path, text: str) -> None:
    time.sleep(0.2)  # long enough for the other process to take the next job
    append(path, text)


def fail(message: str) -> None:
    raise ValueError(message)


def die_unless_in(pid: int, path: Path) -> None:
    if os.getpid() != pid:
        os._exit(3)
    append(path, "here")


def test_one_process_runs_the_jobs_in_order(tmp_path):
    log = tmp_path / "log"
    writer = Writer(processes=1)
    for i in range(3):
        writer.submit(append, log, f"job{i}")
    writer.close()
    lines = [line.split() for line in log.read_text().splitlines()]
    assert [name for name, _ in lines] == ["job0", "job1", "job2"]
    assert len({pid for _, pid in lines}) == 1 and int(lines[0][1]) != os.getpid()


def test_two_processes_share_the_jobs(tmp_path):
    writer = Writer(processes=2)
    for i in range(6):
        writer.submit(wait_and_append, tmp_path / "log", f"job{i}")
    writer.close()
    lines = [line.split() for line in (tmp_path / "log").read_text().splitlines()]
    assert sorted(name for name, _ in lines) == [f"job{i}" for i in range(6)]
    assert len({pid for _, pid in lines}) == 2 and str(os.getpid()) not in {pid for _, pid in lines}


def test_a_job_error_is_raised_by_close(tmp_path):
    writer = Writer()
    writer.submit(append, tmp_path / "log", "before")
    writer.submit(fail, "no ink")
    with pytest.raises(ValueError, match="no ink"):
        writer.close()
    assert (tmp_path / "log").read_text().startswith("before")


def test_the_jobs_of_a_dead_process_are_done_here(tmp_path):
    log = tmp_path / "log"
    writer = Writer(processes=1)
    writer.submit(append, log, "first")
    writer.submit(die_unless_in, os.getpid(), log)
    writer.close()
    lines = [line.split() for line in log.read_text().splitlines()]
    assert [name for name, pid in lines if int(pid) != os.getpid()] == ["first"]
    # the job that killed its process is done here (and "first" again if its report died with the process)
    assert [name for name, pid in lines if int(pid) == os.getpid()] in (["here"], ["first", "here"])


def test_abort_drops_the_jobs(tmp_path):
    writer = Writer()
    writer.submit(append, tmp_path / "log", "late")  # the process is still importing matplotlib and rerun
    writer.abort()
    writer.close()
    assert not (tmp_path / "log").exists()

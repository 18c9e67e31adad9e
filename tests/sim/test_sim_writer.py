"""sim_backend.outputs.Writer: jobs run in order in a spawned process; an error comes back; a dead process's
jobs are done here instead."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from sim_backend.outputs import Writer


def append(path: Path, text: str) -> None:
    with open(path, "a") as fh:
        fh.write(f"{text} {os.getpid()}\n")


def fail(message: str) -> None:
    raise ValueError(message)


def die_unless_in(pid: int, path: Path) -> None:
    if os.getpid() != pid:
        os._exit(3)
    append(path, "here")


def test_jobs_run_in_order_in_another_process(tmp_path):
    log = tmp_path / "log"
    writer = Writer()
    for i in range(3):
        writer.submit(append, log, f"job{i}")
    writer.close()
    lines = [line.split() for line in log.read_text().splitlines()]
    assert [name for name, _ in lines] == ["job0", "job1", "job2"]
    assert {int(pid) for _, pid in lines} != {os.getpid()} and len({pid for _, pid in lines}) == 1


def test_a_job_error_is_raised_by_close(tmp_path):
    writer = Writer()
    writer.submit(append, tmp_path / "log", "before")
    writer.submit(fail, "no ink")
    with pytest.raises(ValueError, match="no ink"):
        writer.close()
    assert (tmp_path / "log").read_text().startswith("before")


def test_the_jobs_of_a_dead_process_are_done_here(tmp_path):
    log = tmp_path / "log"
    writer = Writer()
    writer.submit(append, log, "first")
    writer.submit(die_unless_in, os.getpid(), log)
    writer.close()
    lines = [line.split() for line in log.read_text().splitlines()]
    here = [name for name, pid in lines if int(pid) == os.getpid()]
    assert here == ["first", "here"]  # all of them again, in order


def test_abort_drops_the_jobs(tmp_path):
    writer = Writer()
    writer.submit(append, tmp_path / "log", "late")  # the process is still importing matplotlib and rerun
    writer.abort()
    writer.close()
    assert not (tmp_path / "log").exists()

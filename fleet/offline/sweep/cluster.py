"""Where a sweep's runs go, and the loop that keeps each finished run's row.

By default a LocalCluster of one worker process per core, each with one thread (and numba, OpenMP and OpenBLAS
at one thread); with a scheduler address, an existing Dask cluster (`dask scheduler`, `dask worker`, or
dask-jobqueue's). A run is one task keyed by its run_id. A worker that dies takes no row with it: the scheduler
hands its runs to the others (Dask's allowed-failures, 3 deaths a task); a run that raises is tried once more.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

from common.addresses import AddressError, parse_port
from common.errors import InputError
from fleet.offline.sweep import task
from fleet.offline.sweep.grid import RunSpec
from fleet.offline.sweep.store import Store

ONE_THREAD = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
CONNECT_S = 10.0  # a scheduler that does not answer within this is an error
WORKERS_S = 60.0  # ... and one that has no worker within this
RETRIES = 1


def parse_scheduler(text: str) -> str:
    """'tcp://HOST:PORT' (or tls://) → the same text; InputError naming it otherwise."""
    scheme, sep, rest = text.partition("://")
    host, colon, port = rest.rpartition(":")
    try:
        if not sep or scheme not in ("tcp", "tls") or not colon or not host.strip("[]"):
            raise AddressError("expected tcp://HOST:PORT")
        parse_port(port)
    except AddressError as exc:
        raise InputError(f"--scheduler {text!r}: {exc}") from None
    return text


@contextlib.contextmanager
def connect(scheduler: str | None, workers: int | None = None) -> Iterator[object]:
    """A distributed.Client: on a LocalCluster of `workers` (default: one per core) processes, or on the scheduler
    at the address given (InputError when it does not answer, or has no worker)."""
    from distributed import Client, LocalCluster

    if scheduler is None:
        with (
            LocalCluster(
                n_workers=workers or os.cpu_count() or 1,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                silence_logs=logging.ERROR,
                env=ONE_THREAD,
            ) as local,
            Client(local) as client,
        ):
            yield client
        return
    try:
        remote = Client(scheduler, timeout=CONNECT_S)
    except (OSError, TimeoutError) as exc:
        raise InputError(
            f"--scheduler {scheduler}: no Dask scheduler answered within {CONNECT_S:g} s ({exc})"
        ) from None
    with remote:
        try:
            remote.wait_for_workers(1, timeout=WORKERS_S)
        except TimeoutError:
            raise InputError(f"--scheduler {scheduler}: the scheduler has had no worker for {WORKERS_S:g} s") from None
        yield remote


@dataclass
class Outcome:
    """What became of a sweep's runs: how many rows were kept, and the runs that failed with their error."""

    kept: int = 0
    failed: list[tuple[RunSpec, str]] = field(default_factory=list)


def execute(client: object, specs: Sequence[RunSpec], store: Store, progress: Callable[[], None]) -> Outcome:
    """Run the specs (the longest first), keeping each row as it comes; on any exit (Ctrl-C too) the runs not
    finished are cancelled and every finished row is in the store. A worker with other code ends the sweep."""
    from distributed import as_completed

    order = sorted(specs, key=lambda s: -s.robots * s.duration)
    futures = client.map(  # type: ignore[attr-defined]
        task.run, order, key=[f"sweep-run-{s.run_id}" for s in order], retries=RETRIES, pure=False
    )
    pending = {f.key: f for f in futures}
    spec_of = {f.key: s for f, s in zip(futures, order, strict=True)}
    outcome = Outcome()
    try:
        for future in as_completed(futures):
            pending.pop(future.key, None)
            if future.status == "finished":
                store.add(future.result())
                outcome.kept += 1
            else:
                error = future.exception()
                if isinstance(error, task.CodeMismatch):
                    raise InputError(str(error))
                outcome.failed.append((spec_of[future.key], f"{type(error).__name__}: {error}"))
            future.release()
            progress()
    finally:
        client.cancel(list(pending.values()))  # type: ignore[attr-defined]
    return outcome

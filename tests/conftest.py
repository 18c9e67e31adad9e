"""Test-session setup: processes are spawned, never forked (a forked child of a zenoh process hangs); every zenoh
link is mutual TLS with the certificates of one throwaway lab CA made once per session.

`lab_certs` (session, autouse) creates them in a temporary directory — the manager, the observer and the
planners of TEST_DRONES — and points $TELLO_FLEET_CERTS at it, so fleet.wire.bus sessions and the planner processes
the tests spawn (they inherit the environment) find them. A test with another drone name adds its planner
certificate with `fleet.wire.certs.issue(lab_certs, fleet.wire.certs.planner_name(NAME))` before it opens its hub.
"""

import contextlib
import fcntl
import multiprocessing
import os
import tempfile
from pathlib import Path

import pytest

multiprocessing.set_start_method("spawn", force=True)
os.environ.setdefault("MPLBACKEND", "Agg")

# the drone names tests use (planner certificates are made for these; add a test's new name here)
TEST_DRONES = (
    [f"tello{k}" for k in range(1, 21)]
    + [f"d{k}" for k in range(10)]
    + [f"t{k}" for k in range(1, 5)]
    + ["lat1", "a", "b", "c", "g"]
)


@pytest.fixture(scope="session", autouse=True)
def lab_certs(tmp_path_factory):
    """The session's certificate directory (also $TELLO_FLEET_CERTS)."""
    from fleet.wire import bus, certs

    path = tmp_path_factory.mktemp("lab-certs") / "certs"
    certs.create(path, TEST_DRONES)
    old = os.environ.get(bus.CERTS_ENV)
    os.environ[bus.CERTS_ENV] = str(path)
    yield path
    if old is None:
        os.environ.pop(bus.CERTS_ENV, None)
    else:
        os.environ[bus.CERTS_ENV] = old


# pytest-xdist runs the suite on two workers (`-n 2`, pyproject.toml). What they must not do side by side is
# held by file locks:
# - the host's Tello ports 8889/8890 (djitellopy, `fly`, `calibrate`): one module at a time on the host, in a lock
#   file of the system's temporary directory that every test session shares (a dry run binds free ports instead,
#   fleet.commands.dryrun.world.free_link_ports, and tests/tello's sim-tellos sends its state to one);
# - the CPU, in the session's shared temporary directory: every test shares it (two at a time, one a worker) but
#   the 10-drone lab mission, which needs both cores and runs alone (it is also collected last).
TELLO_PORTS = (
    "tests/fleet/test_fly_errors.py",
    "tests/tello/test_tello_calibrate.py",
    "tests/tello/test_tello_djitellopy.py",
)
ALONE = "tests/fleet/test_dryrun_lab_mission.py"
SHORT_FLIGHT = ("tests/fleet/test_dryrun_flight.py", "tests/fleet/test_replan.py", "tests/fleet/test_console.py")


def _path(item) -> str:
    return item.nodeid.split("::")[0]


@contextlib.contextmanager
def _flock(path, kind: int):
    with open(path, "a") as fh:
        fcntl.flock(fh, kind)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


@pytest.fixture(scope="session")
def turn_lock(tmp_path_factory):
    """turn_lock(name, fcntl.LOCK_SH | LOCK_EX): a context manager holding the session's lock `name` (see above),
    shared by the xdist workers; for a session fixture, which runs before any module's locks."""
    root = tmp_path_factory.getbasetemp().parent  # shared by the xdist workers of this session
    return lambda name, kind: _flock(root / name, kind)


@pytest.fixture(scope="module", autouse=True)
def _take_turns(request, turn_lock):
    """The locks of a module (see above), held while its tests and module fixtures run: the Tello ports
    exclusively; the CPU shared, exclusively by the lab mission."""
    path = request.node.nodeid
    with contextlib.ExitStack() as stack:
        if path.startswith(TELLO_PORTS):  # the host's ports: every test session of this host takes its turn
            stack.enter_context(_flock(Path(tempfile.gettempdir()) / "tello-fleet-tello-ports.lock", fcntl.LOCK_EX))
        stack.enter_context(turn_lock("cpu.lock", fcntl.LOCK_EX if path == ALONE else fcntl.LOCK_SH))
        yield


def pytest_collection_modifyitems(items):
    """The modules of the session's short flight share one xdist group (one flight); the lab mission is last.
    A slow test (a dry run of real processes on a shared 2-core host) is run once more if it fails: a second
    failure is a failure. The reruns are reported (`R` in the progress line, "rerun" in the summary)."""
    for item in items:
        if _path(item) in SHORT_FLIGHT:
            item.add_marker(pytest.mark.xdist_group("short-flight"))
        if item.get_closest_marker("slow") is not None and item.get_closest_marker("flaky") is None:
            item.add_marker(pytest.mark.flaky(reruns=1))
    items.sort(key=lambda item: _path(item) == ALONE)  # stable: collection order otherwise

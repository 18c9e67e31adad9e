"""Test-session setup: processes are spawned, never forked (a forked child of a zenoh process hangs); every zenoh
link is mutual TLS with the certificates of one throwaway lab CA made once per session.

`lab_certs` (session, autouse) creates them in a temporary directory — the manager, the observer and the
planners of TEST_DRONES — and points $TELLO_FLEET_CERTS at it, so fleet.bus sessions and the planner processes
the tests spawn (they inherit the environment) find them. A test with another drone name adds its planner
certificate with `fleet.certs.issue(lab_certs, fleet.certs.planner_name(NAME))` before it opens its hub.
"""

import multiprocessing
import os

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
    from fleet import bus, certs

    path = tmp_path_factory.mktemp("lab-certs") / "certs"
    certs.create(path, TEST_DRONES)
    old = os.environ.get(bus.CERTS_ENV)
    os.environ[bus.CERTS_ENV] = str(path)
    yield path
    if old is None:
        os.environ.pop(bus.CERTS_ENV, None)
    else:
        os.environ[bus.CERTS_ENV] = old


def pytest_collection_modifyitems(items):
    """A slow test (a dry run of real processes on a shared 2-core host) is run once more if it fails: a second
    failure is a failure. The reruns are reported (`R` in the progress line, "rerun" in the summary)."""
    for item in items:
        if item.get_closest_marker("slow") is not None and item.get_closest_marker("flaky") is None:
            item.add_marker(pytest.mark.flaky(reruns=1))

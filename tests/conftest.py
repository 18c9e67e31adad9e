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


# Tests that bind the Tello ports 8889/8890 (djitellopy, dry runs), run process trees or time a real loop: with
# pytest-xdist (`-n 2`, pyproject.toml) they all run on one worker, one at a time, in this order; the other
# worker runs the rest meanwhile. The 10-drone lab mission needs both cores and runs last.
SERIAL = (
    "tests/fleet/test_bus_security.py",
    "tests/fleet/test_console.py",
    "tests/fleet/test_dryrun_",
    "tests/fleet/test_fly_errors.py",
    "tests/fleet/test_manager_signals.py",
    "tests/fleet/test_planner_guard.py",
    "tests/fleet/test_planner_latency.py",
    "tests/fleet/test_planner_node.py",
    "tests/fleet/test_replan.py",
    "tests/fleet/test_state_e2e.py",
    "tests/fleet/test_state_mocap.py",
    "tests/mocap/test_mocap_capture.py",
    "tests/mocap/test_mocap_multicast.py",
    "tests/tello/",
)
LAST = ("tests/fleet/test_dryrun_link_faults.py", "tests/fleet/test_dryrun_lab_mission.py")


def _serial_rank(item) -> int | None:
    """None for a test that may run beside others; else its place in the serial order (LAST at the end)."""
    path = item.nodeid.split("::")[0]
    if not any(path.startswith(prefix) for prefix in SERIAL):
        return None
    return 1 + LAST.index(path) if path in LAST else 0


_niced = False


@pytest.fixture(autouse=True)
def _give_way_to_the_serial_tests(request):
    """Under xdist, a worker that runs a test beside the serial ones gives way to them from then on (nice 10):
    the dry runs keep their timing while the other core runs the rest. The serial group is the largest unit
    and is dealt first, so its worker runs it before any other test (xdist's loadgroup scheduling)."""
    global _niced
    if not _niced and os.environ.get("PYTEST_XDIST_WORKER") and _serial_rank(request.node) is None:
        os.nice(10)
        _niced = True
    yield


def pytest_collection_modifyitems(items):
    """Serial tests share one xdist group, in order (LAST at the end). A slow test (a dry run of real processes
    on a shared 2-core host) is run once more if it fails: a second failure is a failure. The reruns are
    reported (`R` in the progress line, "rerun" in the summary)."""
    for item in items:
        if _serial_rank(item) is not None:
            item.add_marker(pytest.mark.xdist_group("serial"))
        if item.get_closest_marker("slow") is not None and item.get_closest_marker("flaky") is None:
            item.add_marker(pytest.mark.flaky(reruns=1))
    items.sort(key=lambda item: _serial_rank(item) or 0)  # stable: collection order within a rank

"""common.realtime.settle: a fleet process's start-up objects are frozen without a collection (a full one held the
manager's GIL for 0.23 s at take-off, with mocap frames arriving)."""

import subprocess
import sys
import textwrap


def test_settle_freezes_the_start_up_objects_and_runs_no_collection():
    # in a child: freezing is for the rest of a process's life
    child = textwrap.dedent(
        """
        import gc, sys
        from common import realtime

        gc.disable()  # no automatic collection in between: any the callback sees is settle's
        kept = [[i] for i in range(50_000)]
        runs = []
        gc.callbacks.append(lambda phase, info: runs.append(info["generation"]) if phase == "start" else None)
        before = gc.get_freeze_count()
        realtime.settle()
        print(len(runs), gc.get_freeze_count() - before, sys.getswitchinterval())
        """
    )
    out = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=60, check=True)
    collections, frozen, interval = out.stdout.split()
    assert int(collections) == 0
    assert int(frozen) >= 50_000  # the kept lists, at least
    assert float(interval) == 0.0005

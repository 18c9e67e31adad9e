"""Planner processes: start one `tello-fleet planner` per drone (subprocess, never a fork), watch each one's
liveliness token and the age of its last diagnostics (its command), stop them all.

Liveliness: a subscriber on fleet/alive/* with history=True, so tokens declared before it count. A process
that crashed loses its token within milliseconds; a hung one within about 0.75 × its lease. Diagnostics on
fleet/diag/<drone> are decoded and handed to `on_diag` (the flight log); malformed ones are counted.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import zenoh

from fleet.wire import bus
from fleet.wire.messages import PlannerDiag

log = logging.getLogger(__name__)


def planner_command(drone: str, hub: str, certs_dir: str | Path | None, args: Sequence[str] = ()) -> list[str]:
    """`python -m fleet.cli planner --drone DRONE --hub HUB [--certs DIR] ARGS…` (no --certs: the planner reads
    $TELLO_FLEET_CERTS)."""
    certs = () if certs_dir is None else ("--certs", str(certs_dir))
    return [sys.executable, "-m", "fleet.cli", "planner", "--drone", drone, "--hub", hub, *certs, *args]


class PlannerSupervisor:
    """The planners of `drones` (name -> its arguments after `--drone NAME --hub HUB`, e.g. --address, --rate),
    connected to the hub at `hub`; log_dir : where each one's stderr goes (planner-<name>.log), None for ours;
    certs_dir : the lab's certificate directory passed to each as --certs (None: they read $TELLO_FLEET_CERTS).
    """

    def __init__(
        self,
        session: zenoh.Session,
        drones: Mapping[str, Sequence[str]],
        hub: str,
        *,
        log_dir: Path | None = None,
        on_diag: Callable[[PlannerDiag, int], None] | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        certs_dir: str | Path | None = None,
    ) -> None:
        self.drones = {name: tuple(args) for name, args in drones.items()}
        self.hub, self.log_dir = hub, log_dir
        self.certs_dir = certs_dir
        self._clock = clock_ns
        self._on_diag = on_diag
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._last_diag_ns: dict[str, int] = {}
        self.diag_count: dict[str, int] = dict.fromkeys(self.drones, 0)
        self.malformed = 0
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: list = []
        self._alive_sub = session.liveliness().declare_subscriber(bus.key_all("alive"), self._on_alive, history=True)
        self._diag_sub = session.declare_subscriber(bus.key_all("diag"), self._on_diag_sample)

    # --- zenoh callbacks ---------------------------------------------------------------------------------------
    def _on_alive(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(name)
            else:
                self._alive.discard(name)
        log.info("planner %s %s", name, "alive" if sample.kind == zenoh.SampleKind.PUT else "gone")

    def _on_diag_sample(self, sample: zenoh.Sample) -> None:
        now = self._clock()
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            diag = PlannerDiag.decode(sample.payload)
        except ValueError as exc:
            self.malformed += 1
            log.debug("planner %s: malformed diagnostics skipped: %s", name, exc)
            return
        with self._lock:
            self._last_diag_ns[name] = now
            self.diag_count[name] = self.diag_count.get(name, 0) + 1
        if self._on_diag is not None:
            self._on_diag(diag, now)

    # --- processes ---------------------------------------------------------------------------------------------
    def start(self) -> None:
        """Spawn every planner: `python -m fleet.cli planner --drone NAME --hub HUB [--certs DIR] ARGS…`, after
        compiling (or loading) the planner kernel's disk cache once here, so that ten planners never compile it at
        once."""
        if any(_kernel_of(args) == "numba" for args in self.drones.values()):
            subprocess.run(
                [sys.executable, "-m", "planner.warm"],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                check=False,
                timeout=WARM_TIMEOUT_S,
            )
        for name, args in self.drones.items():
            cmd = planner_command(name, self.hub, self.certs_dir, args)
            err = None
            if self.log_dir is not None:
                err = open(self.log_dir / f"planner-{name}.log", "wb")  # closed in close()
                self._logs.append(err)
            # its own session: a Ctrl-C at the terminal reaches the manager alone, which lands the fleet; a
            # planner whose manager is gone lands its drone itself (fleet.wire.beacon)
            self.procs[name] = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True
            )

    def wait_alive(self, timeout_s: float) -> list[str]:
        """Wait up to timeout_s for every planner's token; the names still missing."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            missing = [n for n in self.drones if not self.alive(n)]
            if not missing:
                return []
            if any(p.poll() is not None for n, p in self.procs.items() if n in missing):
                break
            time.sleep(0.05)
        return [n for n in self.drones if not self.alive(n)]

    def alive(self, name: str) -> bool:
        """Its liveliness token is up (and, if this supervisor started it, its process has not exited)."""
        with self._lock:
            up = name in self._alive
        proc = self.procs.get(name)
        return up and (proc is None or proc.poll() is None)

    def command_age_s(self, name: str) -> float:
        """Seconds since its last diagnostics (inf before any)."""
        with self._lock:
            last = self._last_diag_ns.get(name)
        return float("inf") if last is None else (self._clock() - last) / 1e9

    def signal(self, name: str, sig: int) -> None:
        """Send `sig` to one planner's process (fault injection: SIGKILL = dead, SIGSTOP = hung)."""
        self.procs[name].send_signal(sig)

    def close(self, timeout_s: float = 3.0) -> dict[str, int | None]:
        """Stop every planner (SIGCONT, SIGTERM, then SIGKILL after timeout_s); their exit codes."""
        for proc in self.procs.values():
            if proc.poll() is None:
                try:
                    os.kill(proc.pid, signal.SIGCONT)
                    proc.terminate()
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        codes: dict[str, int | None] = {}
        for name, proc in self.procs.items():
            try:
                codes[name] = proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                codes[name] = proc.wait(2.0)
        for fh in self._logs:
            fh.close()
        for sub in (self._alive_sub, self._diag_sub):
            sub.undeclare()
        return codes


WARM_TIMEOUT_S = 300.0  # a first compile takes ≈ 20 s on an idle 2-core machine


def _kernel_of(args: Sequence[str]) -> str:
    """The --kernel a planner's arguments select (numba by default)."""
    return args[args.index("--kernel") + 1] if "--kernel" in args[:-1] else "numba"
